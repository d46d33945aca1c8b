"""Pre-flight refusals of ``skyweave mission run``: checked on the loaded scenario before any
process starts (issue 11 item 6, issue 13 items 3 and 5). Pure functions; each raises
:class:`companion.usage.UsageError` (``error: <field>: <problem>``, exit 2) or returns the
warnings to log.

* :func:`check_flyable`: the JSBSim aircraft flies ``min_airspeed_mps`` to ``max_airspeed_mps``
  (``aircraft/skyweave_uav/envelope.json``, :func:`companion.envelope.load_envelope`) and starts
  airborne at its start velocity: a UAV start speed or a leader segment speed outside that band
  cannot be flown (the shipped ``paper`` starts at rest, its leader flies 16 m/s).
* :func:`check_clear_start`: an obstacle present at t = 0 inside the formation (within
  ``radius_m + r_s_m`` of the leader) or within ``r_s_m`` of a UAV start.
* :func:`check_observable`: with obstacles, fusion needs at least
  :data:`companion.pipeline.track.MIN_REPORTS` UAVs (ranges from 4 positions fix 3-D position
  and velocity); fewer is refused unless ``allow_unobservable`` (then a warning).
"""

from __future__ import annotations

import numpy as np

from companion.envelope import AircraftEnvelope
from companion.pipeline.track import MIN_REPORTS
from companion.scenario import Scenario
from companion.usage import UsageError

#: Slack on the airspeed band, m/s (the leader's speed is horizontal; rounding in the files).
SPEED_TOLERANCE_MPS: float = 1e-6


def check_flyable(scn: Scenario, env: AircraftEnvelope) -> None:
    """Refuse a scenario whose UAV starts or leader speeds are outside the aircraft's airspeed band."""
    lo, hi = env.min_airspeed_mps, env.max_airspeed_mps
    alt = ("use a fixed-wing scenario (`skyweave mission run fixedwing`) or the kinematic in-process "
           "reproduction (`skyweave reproduce`)")
    for i, u in enumerate(scn.uavs):
        v = float(np.linalg.norm(u.start_vel_enu_mps))
        if not lo - SPEED_TOLERANCE_MPS <= v <= hi + SPEED_TOLERANCE_MPS:
            raise UsageError(f"uav[{i}].start_vel_enu_mps",
                             f"start speed {v:.3g} m/s is outside the {env.name} airspeed band "
                             f"{lo:.3g}-{hi:.3g} m/s: the JSBSim aircraft starts airborne and cannot fly this "
                             f"scenario; {alt}")
    for i, g in enumerate(scn.leader.segments):
        for name, v in (("speed_mps", g.speed_mps), ("speed_end_mps", g.speed_end_mps)):
            if v is not None and not lo - SPEED_TOLERANCE_MPS <= v <= hi + SPEED_TOLERANCE_MPS:
                raise UsageError(f"leader.segment[{i}].{name}",
                                 f"{v:.3g} m/s is outside the {env.name} airspeed band {lo:.3g}-{hi:.3g} m/s "
                                 f"(the formation cannot follow it); {alt}")


def check_clear_start(scn: Scenario) -> None:
    """Refuse an obstacle present at t = 0 inside the formation or within r_s of a UAV start."""
    leader = np.asarray(scn.leader.start_enu_m, dtype=np.float64)
    starts = np.array([u.start_enu_m for u in scn.uavs], dtype=np.float64)
    for j, o in enumerate(scn.obstacles):
        if not o.active(0.0):
            continue
        p = o.position_at(0.0)
        d_leader = float(np.linalg.norm(p - leader))
        if d_leader < scn.radius_m + scn.r_s_m:
            raise UsageError(f"obstacle[{j}].position_enu_m",
                             f"obstacle {o.name!r} is inside the formation at t = 0 ({d_leader:.3g} m from the "
                             f"leader < radius_m + r_s_m = {scn.radius_m + scn.r_s_m:g} m)")
        d = np.linalg.norm(starts - p, axis=1)
        i = int(np.argmin(d))
        if d[i] < scn.r_s_m:
            raise UsageError(f"obstacle[{j}].position_enu_m",
                             f"obstacle {o.name!r} is within r_s_m = {scn.r_s_m:g} m of UAV {scn.uavs[i].uav_id} "
                             f"at t = 0 ({d[i]:.3g} m)")


def check_observable(scn: Scenario, allow_unobservable: bool = False) -> list[str]:
    """Refuse (or, with ``allow_unobservable``, warn about) obstacles that the formation cannot fuse."""
    if not scn.obstacles or len(scn.uavs) >= MIN_REPORTS:
        return []
    text = (f"{len(scn.uavs)} UAVs cannot fuse an obstacle fix (fusion needs {MIN_REPORTS} reports) and the "
            f"scenario has {len(scn.obstacles)} obstacle(s): they will never be tracked or avoided")
    if not allow_unobservable:
        raise UsageError("--uavs", f"{text}; fly >= {MIN_REPORTS} UAVs or pass --allow-unobservable")
    return [f"--allow-unobservable: {text}"]


def preflight(scn: Scenario, env: AircraftEnvelope, *, allow_unobservable: bool = False) -> list[str]:
    """Every pre-flight check of the JSBSim mission; returns the warnings to log."""
    check_flyable(scn, env)
    check_clear_start(scn)
    return check_observable(scn, allow_unobservable)
