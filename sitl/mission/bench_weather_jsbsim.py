"""The weather table flown as JSBSim lockstep missions (issue 15, ``bench_weather --mission jsbsim``).

Turbulence exists only in JSBSim (``atmosphere/turb-type``, Milspec/Tustin), so every condition of this
table is a multi-process lockstep mission through the launcher (:func:`sitl.mission.launcher.run`):
the scenario cut to ``duration_s`` with its obstacles removed (following error only; no avoidance or
VFEO samples), its first ``uavs`` UAVs, per condition x follower x seed. Conditions:

* ``calm``; ``crosswind 6 m/s`` (perpendicular to the first leader leg, as the in-process table);
* ``turbulence moderate``: JSBSim Milspec, severity 4, 15.24 m/s (30 kt) at 20 ft;
* ``GPS noise 1 m``: 1 m 1-sigma per horizontal axis, 1.5 m vertically, 5 Hz fixes;
* ``all``: the three together (the ``[environment]`` of ``fixedwing_wind.toml``).

A condition without turbulence or navigation error has no random input to the following error of a
lockstep JSBSim mission (JSBSim and the lockstep clock are deterministic; the echo noise moves only
obstacle tracks, and there are no obstacles here): it is flown with one seed and marked deterministic.
Results are cached per (scenario, condition, follower, seed, duration, uavs) in the ``--cache`` JSON,
so the table can be built over several heavy-lock holds.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

from companion.environment import EnvironmentSpec
from sitl.mission import launcher
from sitl.scenario_toml import scenario_to_toml

log = logging.getLogger("skyweave.bench.weather")

#: moderate turbulence, JSBSim Milspec (MIL-F-8785C): severity 4, wind at 20 ft 15.24 m/s (30 kt)
TURBULENCE = dict(turbulence="milspec", turbulence_severity=4, turbulence_wind_20ft_mps=15.24)
GPS = dict(gps_noise_m=1.0, gps_hz=5.0)


def jsbsim_conditions(wind: dict) -> dict[str, EnvironmentSpec]:
    """The JSBSim table's conditions; ``wind``: the crosswind fields (``wind_speed_mps``, ``wind_from_deg``)."""
    return {"calm": EnvironmentSpec(), "crosswind 6 m/s": EnvironmentSpec(**wind),
            "turbulence moderate": EnvironmentSpec(**TURBULENCE), "GPS noise 1 m": EnvironmentSpec(**GPS),
            "all (wind + turb. + GPS)": EnvironmentSpec(**wind, **TURBULENCE, **GPS)}


def is_random(env: EnvironmentSpec) -> bool:
    """Whether a condition has a random input that reaches the following error (module docstring)."""
    return env.has_turbulence or env.has_navigation_error


def fly(scn, out_dir: Path, duration_s: float, uavs: int) -> dict:
    """One lockstep JSBSim mission of ``scn`` (obstacles removed) through the launcher; its summary."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    path = out_dir.parent / f"{out_dir.name}.toml"
    path.write_text(scenario_to_toml(dataclasses.replace(scn, obstacles=()), header_comment="bench_weather"))
    argv = [str(path), "--out", str(out_dir), "--overwrite", "--quiet", "--no-plots",
            "--duration", f"{duration_s:g}", "--uavs", str(uavs)]
    t0 = time.perf_counter()
    s = launcher.run(argv)
    log.info("%s: following error %s m, status %s, %.0f s wall", out_dir.name, s.get("following_error_mean_m"),
             s.get("status"), time.perf_counter() - t0)
    return s


def jsbsim_following_table(scn, conditions: dict[str, EnvironmentSpec], seeds, followers, duration_s: float,
                           uavs: int, out_dir: Path, load_cache, save_cache, mean_ci, only=None,
                           budget_s: float | None = None) -> list[dict]:
    """Rows (condition, follower, mean, ci95, per seed, wall) as the in-process table; flies only the
    missing keys of conditions in ``only`` (None: all), stops flying after ``budget_s`` wall seconds."""
    t0 = time.perf_counter()
    rows = []
    for cname, env in conditions.items():
        for fk in followers:
            errs, walls = [], []
            for s in (seeds if is_random(env) else seeds[:1]):
                key = f"jsbsim|{scn.name}|{cname}|{fk}|{int(s)}|{duration_s:g}|{uavs}"
                got = load_cache().get(key)
                over = budget_s is not None and time.perf_counter() - t0 > budget_s
                if got is None and (only is None or cname in only) and not over:
                    sc = dataclasses.replace(scn, seed=int(s), environment=env,
                                             follower=dataclasses.replace(scn.follower, kind=fk))
                    tag = f"{cname.split()[0]}-{fk}-s{int(s)}"
                    summ = fly(sc, out_dir / tag, duration_s, uavs)
                    got = dict(following_error_mean_m=summ.get("following_error_mean_m"),
                               p95_m=summ.get("following_error_p95_m"), status=summ.get("status"),
                               real_time_factor=summ.get("real_time_factor"), fly_wall_s=summ.get("fly_wall_s"))
                    save_cache(key, got)
                if got is not None and got.get("following_error_mean_m") is not None:
                    errs.append(float(got["following_error_mean_m"]))
                    walls.append(got.get("fly_wall_s"))
            if errs:
                m, h = mean_ci(errs)
                rows.append(dict(condition=cname, follower=fk, mean_m=m, ci95_m=h, per_seed_m=errs,
                                 deterministic=not is_random(env)))
    return rows


__all__ = ["GPS", "TURBULENCE", "fly", "is_random", "jsbsim_conditions", "jsbsim_following_table"]
