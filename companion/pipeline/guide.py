"""Stage 4 (guide): VFEO velocity v2, avoidance v1 and N-HSF fusion (eq. 61-63) of one cycle.

Pure; the companion processes call it on the whole formation (each keeps its own row) and the
in-process runner on every UAV.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from companion.envelope import load_envelope
from companion.fusion.obstacle import POS
from companion.guidance.nhsf import ReachModel, deconflict, nhsf_step
from companion.guidance.reach import lateral_accel_limit
from companion.pipeline.types import GuidanceResult, PlanResult, Track
from companion.scenario import Scenario


@lru_cache(maxsize=1)
def _aircraft_limits() -> tuple[float, float, float, float]:
    """(lateral acceleration limit m/s^2, lowest airspeed m/s, climb rate m/s, sink rate m/s) of the
    shipped aircraft (read once)."""
    env = load_envelope()
    return (lateral_accel_limit(env.max_bank_rad, env.max_load_factor), env.min_airspeed_mps,
            env.max_climb_rate_mps, env.max_sink_rate_mps)


def reach_model(scn: Scenario, dt_s: float) -> ReachModel | None:
    """The avoidance's vehicle-response model (``[avoidance] reach``), or None for ``instant``.

    ``envelope``: lateral acceleration ``g tan(max_bank)`` capped by the load factor, and the lowest
    speed, from the aircraft's measured envelope (``aircraft/skyweave_uav/envelope.json``)."""
    av = scn.avoidance
    kind = av.reach
    if kind == "auto":
        kind = "envelope" if scn.follower.dynamics == "fixedwing" else "instant"
    if kind == "instant":
        return None
    a_max, v_min, climb, sink = _aircraft_limits()
    return ReachModel(response_s=av.response_s, max_accel_mps2=a_max,
                      delay_s=av.reach_delay_s if av.reach_delay_s > 0 else dt_s, min_speed_mps=v_min,
                      max_climb_mps=climb, max_sink_mps=sink)


def guide(scn: Scenario, pos, vel, v_path, plan: PlanResult | None, tracks: tuple[Track, ...], dt_s: float,
          time_s: float | None = None) -> GuidanceResult:
    """VFEO velocity v2, avoidance v1 and N-HSF (eq. 61-63) for one cycle.

    v2 = (u*_i - u_i) / time-to-go, the time-to-go being ``plan.targets.time_s - time_s`` (>= ``dt_s``;
    one cycle for the paper's 1 s control = 1 s sensing)."""
    P = pos.shape[0]
    v2 = np.zeros((P, 3))
    v3 = np.asarray(v_path, dtype=np.float64).copy()
    if plan is not None and plan.vfeo_triggered and scn.vfeo.mode == "velocity":
        togo = dt_s if time_s is None else max(plan.targets.time_s - time_s, dt_s)
        v2 = (plan.targets.targets_enu_m - pos) / togo
        v3 = np.zeros((P, 3))           # full-rank position task: empty null space
    v = v3 + scn.avoidance.k2 * v2
    active = np.zeros(P, dtype=bool)
    dmin = np.full(P, np.inf)
    av = scn.avoidance
    reach = reach_model(scn, dt_s) if av.enabled and tracks else None
    # nearest obstacle last, so that its projection is the one the command ends with
    order = sorted(tracks, key=lambda t: -float(np.min(np.linalg.norm(pos - t.estimate.position_enu_m, axis=1))))

    def obstacle_pass(v):
        nonlocal active, dmin
        for tr in (order if av.enabled else ()):
            est = tr.estimate
            sig = float(np.sqrt(max(np.max(np.linalg.eigvalsh(est.covariance[POS, POS])), 0.0)))
            # an ambiguous (mirror) estimate's covariance spans both hypotheses (sig >= their distance):
            # the margin cap is lifted to sig so that the sphere also contains the other one
            cap = max(av.max_margin_m, sig) if est.status == "ambiguous" else av.max_margin_m
            rs = (scn.r_s_m + min(av.margin_sigma * (sig if np.isfinite(sig) else np.inf), cap)
                  + av.clearance_margin_m)
            res = nhsf_step(v, np.zeros((P, 3)), pos, est.position_enu_m, est.velocity_enu_mps, safety_radius_m=rs,
                            gain_per_s=av.gain_per_s, dt_s=dt_s, k1=av.k1, k2=1.0, projection=av.projection,
                            trigger=av.trigger, obstacle_feedforward=av.obstacle_feedforward,
                            horizon_s=av.horizon_s, vel_enu_mps=vel, reach=reach)
            v = res.velocity_enu_mps
            active |= res.triggered
            dmin = np.minimum(dmin, res.predicted_min_distance_m)
        return v

    v = obstacle_pass(v)
    if av.enabled and av.deconflict and P > 1:
        # eq. (15) between UAVs, then the obstacle task again (it has the last word)
        v, _ = deconflict(v, pos, r_min_m=scn.r_min_m, horizon_s=max(av.horizon_s, dt_s))
        v = obstacle_pass(v)
    return GuidanceResult(v_path_enu_mps=np.asarray(v_path, dtype=np.float64), v_sense_enu_mps=v2,
                          v_cmd_enu_mps=v, avoid_active=active, predicted_min_distance_m=dmin)
