"""Following error of one JSBSim aircraft in turbulence, the companion chain in-process (issue 15:
where the 3 m following-error goal is lost, and which loop a retune would have to change).

No MAVLink, no mesh, no lockstep: one trimmed JSBSim UAV at 100 m in JSBSim's Milspec turbulence
(:func:`sitl.weather.apply_turbulence`, the autopilot's own seeding), its VFT a point moving east at
25 m/s from the aircraft's start. Every ``dt_cmd_s`` (the mission cycle, 0.5 s) the analytic follower
``v_cmd = (u_ie(t + L) - u) / L`` and the companion's :class:`companion.pipeline.actuate.Actuator`
(the velocity loop with time constant ``vel_tau_s``, the setpoint tracker; the true state as its
telemetry) give the SET_ATTITUDE_TARGET; the SITL autopilot's :class:`sitl.control.AttitudeController`
(``gains``) flies it at the physics rate (120 Hz). Figures over ``[t_from_s, duration_s]`` at the
command instants: the mean of ``|u - u_ie|`` (eq. 13) and the RMS of its along-track, cross-track and
vertical components, m. Everything is deterministic in ``seed`` (JSBSim's turbulence generator).

``python -m sitl.gust_probe`` prints the variants of :data:`VARIANTS` over seeds (a heavy command:
JSBSim, about 3 s CPU per 200 s flight).
"""

from __future__ import annotations

import argparse
import bisect
import dataclasses
import math
import sys

import numpy as np
from scipy import stats

from companion import seeds
from companion.constants import VEL_LOOP_TAU_S
from companion.environment import EnvironmentSpec
from companion.envelope import load_envelope
from companion.pipeline.actuate import Actuator
from sitl.control import AttitudeController, AttitudeGains
from sitl.jsbsim_sim import InitialCondition, JsbsimSim
from sitl.weather import apply_turbulence

#: moderate Milspec turbulence, as the weather table and fixedwing_wind
TURBULENCE = EnvironmentSpec(turbulence="milspec", turbulence_severity=4, turbulence_wind_20ft_mps=15.24)


def seen_state(hist_t: list, hist_p: list, hist_v: list, t_s: float, fix_hz: float, delay_s: float,
               noise_m: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """What the companion's telemetry says at command time ``t_s`` (s): the truth of the last fix on the
    ``fix_hz`` grid at or before ``t_s - delay_s`` (0 Hz: no grid), dead-reckoned to ``t_s`` with that
    fix's velocity (as the SITL autopilot's navigation model and the companion's lockstep extrapolation
    do), plus ``noise_m`` [3] m on the position. ``hist_*``: the per-physics-step truth (time s, ENU
    position m, ENU velocity m/s), ascending in time. Returns ``(position [3] m, velocity [3] m/s)``."""
    t_seen = t_s - delay_s
    t_fix = math.floor(t_seen * fix_hz + 1e-9) / fix_hz if fix_hz > 0 else t_seen
    i = max(0, min(len(hist_t) - 1, bisect.bisect_right(hist_t, t_fix + 1e-9) - 1))
    v = hist_v[i]
    p = hist_p[i] + v * (t_s - hist_t[i])
    return (p + noise_m if noise_m is not None else p), v


def fly(seed: int, *, duration_s: float = 200.0, t_from_s: float = 30.0, dt_cmd_s: float = 0.5,
        lookahead_s: float = 2.0, vel_tau_s: float = VEL_LOOP_TAU_S, gains: AttitudeGains = AttitudeGains(),
        env: EnvironmentSpec = TURBULENCE, airspeed_mps: float = 25.0, rate_hz: float = 120.0,
        fix_hz: float = 0.0, delay_s: float = 0.0, gps_noise_m: float = 0.0, predict: bool = False) -> dict:
    """One flight (module docstring): ``{"mean_m", "rms_along_m", "rms_cross_m", "rms_up_m"}``.

    Telemetry (issue 15, session 9): ``fix_hz`` > 0 and / or ``delay_s`` > 0 give the companion the
    state :func:`seen_state` says (the mission's 5 Hz navigation fixes, dead-reckoned, and the
    telemetry's staleness) instead of the truth at the command instant; ``gps_noise_m`` adds white
    position noise per fix (1 sigma horizontally, 1.5 sigma vertically, the scenario convention),
    drawn from ``seeds.stream(seed, "navigation")``. The error figures are of the TRUE position.
    ``predict``: the companion compensates the fix's age ``tau = t - t_fix`` with its own last
    commanded acceleration ``a``: ``v + a tau``, ``u + a tau^2 / 2`` (a delay-compensated loop; the
    mission would need the fix time from the autopilot, e.g. GPS_RAW_INT's ``time_usec``)."""
    envl = load_envelope()
    sim = JsbsimSim(rate_hz=rate_hz)
    st = sim.reset(InitialCondition((0.0, 0.0, 100.0), 0.0, airspeed_mps))
    apply_turbulence(sim, env, seed)
    ctl = AttitudeController(gains, sim.dt_s, trim_alpha_fn=envl.trim_alpha_at, trim_airspeed_mps=airspeed_mps,
                             trim_throttle=sim.trim.throttle)
    act = Actuator(vel_tau_s)
    p0 = np.array(st.position_enu_m, dtype=np.float64)
    v_l = np.array([airspeed_mps, 0.0, 0.0])
    every = max(1, int(round(dt_cmd_s * rate_hz)))
    errs = []
    sp = None
    seen = fix_hz > 0 or delay_s > 0 or gps_noise_m > 0
    hist_t, hist_p, hist_v = [], [], []
    rng = seeds.stream(int(seed), "navigation")
    sigma = np.array([gps_noise_m, gps_noise_m, 1.5 * gps_noise_m])
    noise, noise_fix = None, None
    a_prev = None
    for k in range(int(round(duration_s * rate_hz))):
        if seen:
            hist_t.append(st.time_s)
            hist_p.append(np.asarray(st.position_enu_m, dtype=np.float64))
            hist_v.append(np.asarray(st.velocity_enu_mps, dtype=np.float64))
        if k % every == 0:
            t = st.time_s
            u_true = np.asarray(st.position_enu_m, dtype=np.float64)
            u, v = u_true, st.velocity_enu_mps
            if seen:
                if gps_noise_m > 0:
                    n_fix = math.floor((t - delay_s) * fix_hz + 1e-9) if fix_hz > 0 else k
                    if n_fix != noise_fix:
                        noise, noise_fix = rng.standard_normal(3) * sigma, n_fix
                u, v = seen_state(hist_t, hist_p, hist_v, t, fix_hz, delay_s, noise)
                if predict and a_prev is not None:
                    t_seen = t - delay_s
                    age = t - (math.floor(t_seen * fix_hz + 1e-9) / fix_hz if fix_hz > 0 else t_seen)
                    u, v = u + 0.5 * a_prev * age * age, v + a_prev * age
            v_cmd = (p0 + v_l * (t + lookahead_s) - u) / lookahead_s
            a_prev, sp = act.update(t, u, v, st.yaw_rad, v_cmd, st.airspeed_mps)
            if t >= t_from_s:
                errs.append(u_true - (p0 + v_l * t))
        cmd = ctl.update(sp.roll_rad, sp.pitch_rad, sp.thrust, st)
        sim.set_controls(cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        st = sim.step()
    e = np.array(errs)
    return {"mean_m": float(np.linalg.norm(e, axis=1).mean()), "rms_along_m": float(np.sqrt(np.mean(e[:, 0] ** 2))),
            "rms_cross_m": float(np.sqrt(np.mean(e[:, 1] ** 2))), "rms_up_m": float(np.sqrt(np.mean(e[:, 2] ** 2)))}


_G = AttitudeGains()
#: name -> keyword arguments of :func:`fly`
VARIANTS: dict[str, dict] = {
    "shipped (tau 1 s, L 2 s, 2 Hz)": {},
    "autopilot pitch kp/ki x2": {"gains": dataclasses.replace(_G, pitch_kp=2 * _G.pitch_kp, pitch_ki=2 * _G.pitch_ki)},
    "companion velocity loop tau 0.5 s": {"vel_tau_s": 0.5},
    "follower L 1 s": {"lookahead_s": 1.0},
    "companion at 4 Hz": {"dt_cmd_s": 0.25},
    "calm (no turbulence)": {"env": EnvironmentSpec()},
    # session 9: the mission's telemetry (5 Hz navigation fixes dead-reckoned, 0.05 s mean staleness of
    # the 10 Hz LOCAL_POSITION_NED / ATTITUDE stream), then with the 1 m GPS noise of fixedwing_wind
    "5 Hz fixes + 0.05 s delay": {"fix_hz": 5.0, "delay_s": 0.05},
    "5 Hz fixes + 0.05 s delay + tau 0.5 s": {"fix_hz": 5.0, "delay_s": 0.05, "vel_tau_s": 0.5},
    "5 Hz fixes + 0.05 s delay + GPS 1 m": {"fix_hz": 5.0, "delay_s": 0.05, "gps_noise_m": 1.0},
    "5 Hz fixes + 0.05 s delay + GPS 1 m + tau 0.5 s": {"fix_hz": 5.0, "delay_s": 0.05, "gps_noise_m": 1.0,
                                                      "vel_tau_s": 0.5},
    "5 Hz fixes + 0.05 s delay + predicted": {"fix_hz": 5.0, "delay_s": 0.05, "predict": True},
    "5 Hz fixes + 0.05 s delay + predicted + tau 0.5 s": {"fix_hz": 5.0, "delay_s": 0.05, "predict": True,
                                                          "vel_tau_s": 0.5},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.gust_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=200.0)
    ap.add_argument("--variants", default="", help="names separated by ';' (or ',' when no name has one; "
                    "default: all)")
    a = ap.parse_args(argv)
    names = [v.strip() for v in a.variants.split(";" if ";" in a.variants else ",") if v.strip()] or list(VARIANTS)
    print("| variant | mean |u - u_ie| m (95 % CI) | per seed m | RMS along / cross / up m |")
    print("|---|---|---|---|")
    for name in names:
        rows = [fly(s, duration_s=a.duration, **VARIANTS[name]) for s in range(a.seeds)]
        m = np.array([r["mean_m"] for r in rows])
        h = stats.t.ppf(0.975, m.size - 1) * m.std(ddof=1) / math.sqrt(m.size) if m.size > 1 else math.nan
        comp = " / ".join(f"{np.mean([r[k] for r in rows]):.2f}" for k in ("rms_along_m", "rms_cross_m", "rms_up_m"))
        print(f"| {name} | {m.mean():.3f} (+- {h:.3f}) | {', '.join(f'{x:.2f}' for x in m)} | {comp} |", flush=True)
    return 0


__all__ = ["TURBULENCE", "VARIANTS", "fly", "main"]

if __name__ == "__main__":
    sys.exit(main())
