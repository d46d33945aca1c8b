"""Stage 3 (plan): the VFTs (eq. 10-12) and the VFEO decision (eq. 56-59) for the next sensing instant.

Pure; called by the MUAV process and the in-process runner alike. Inputs are the MUAV's own
belief (states it received, its tracks), never ground truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from companion.awpf.fixedwing import FixedWingDynamics
from companion.fusion import formation_crlb as fc
from companion.fusion import vft
from companion.fusion.obstacle import predict_state
from companion.fusion.vfeo import plan_formation
from companion.guidance.nhsf import closest_approach
from companion.pipeline.types import MissionState, PlanResult
from companion.records import FormationTargets, ObstacleEstimate
from companion.scenario import Scenario


def nominal_targets(scn: Scenario, leader_path, time_s: float) -> FormationTargets:
    """Uniform VFTs (eq. 10-12) of the leader at ``time_s`` (plus the scenario's altitude offsets)."""
    ft = vft.formation_targets(time_s, scn.uav_ids, leader_path.position(time_s), leader_path.velocity(time_s),
                               scn.radius_m, orientation=scn.orientation)
    return with_altitude_offsets(scn, ft)


def with_altitude_offsets(scn: Scenario, ft: FormationTargets) -> FormationTargets:
    """``ft`` with ``scn.altitude_offsets_m`` added to the VFT altitudes (unchanged when there are none)."""
    if not scn.altitude_offsets_m or not any(scn.altitude_offsets_m):
        return ft
    t = np.array(ft.targets_enu_m)
    t[:, 2] += np.asarray(scn.altitude_offsets_m)
    return replace(ft, targets_enu_m=t)


def plan_targets(scn: Scenario, leader_path, state: MissionState, next_time_s: float, v_max_mps: float) -> PlanResult:
    """VFTs for ``next_time_s`` and the VFEO decision (Section IV-B) against the nearest tracked obstacle."""
    nominal = nominal_targets(scn, leader_path, next_time_s)
    if not state.tracks or state.range_var_m2 is None:
        return PlanResult(nominal, nominal, float("nan"), False, float("nan"), -1)
    dt = next_time_s - state.time_s
    best = None
    for tr in state.tracks:
        est = tr.estimate
        dist = float(np.min(np.linalg.norm(state.position_enu_m - est.position_enu_m, axis=1)))
        if best is None or dist < best[0]:
            best = (dist, tr)
    tr = best[1]
    threat = is_threat(scn, tr.estimate, nominal)
    if not scn.vfeo.enabled or (scn.vfeo.gating == "threat" and not threat):
        o = np.concatenate([tr.estimate.position_enu_m, tr.estimate.velocity_enu_mps])
        e = predicted_eps_p(scn, o, dt, nominal, state)
        return PlanResult(nominal, nominal, e, False, float("nan"), tr.index)
    try:
        with np.errstate(all="ignore"):
            targets, res, e_plan = plan_formation(tr.estimate, nominal, state.position_enu_m,
                                                  range_var=state.range_var_m2, rate_var=state.rate_var_m2ps2,
                                                  dt_s=dt, zeta_m=scn.vfeo.trigger_threshold_m(scn.zeta_m),
                                                  method=scn.vfeo.method,
                                                  orientation=scn.orientation, r_min_m=scn.r_min_m,
                                                  r_s_m=scn.r_s_m, v_max_mps=v_max_mps,
                                                  altitude_offsets_m=altitude_offsets(scn),
                                                  fusion_model=scn.sensing.fusion_model)
    except (AttributeError, ValueError, np.linalg.LinAlgError) as exc:   # solver failure: keep the nominal VFTs
        return PlanResult(nominal, nominal, float("nan"), False, float("nan"), tr.index, error=str(exc))
    e_vfeo = float("nan") if res is None else float(res.eps_p_m)
    if res is not None and scn.vfeo.reject_worse and not e_vfeo < float(e_plan):
        return PlanResult(nominal, nominal, float(e_plan), False, e_vfeo, tr.index, rejected=True)
    return PlanResult(nominal, targets, float(e_plan), res is not None, e_vfeo, tr.index)


def altitude_offsets(scn: Scenario) -> np.ndarray | None:
    """The formation's altitude offsets ``[P]`` (m) that VFEO's (57b) keeps, ``None`` when there are none."""
    if not scn.altitude_offsets_m or not any(scn.altitude_offsets_m):
        return None
    return np.asarray(scn.altitude_offsets_m, dtype=np.float64)


def predicted_eps_p(scn: Scenario, obstacle_state, dt_s: float, nominal: FormationTargets, state: MissionState) -> float:
    """eps_P at the next instant for the nominal VFTs with the bound of ``sensing.fusion_model`` (m)."""
    vel = np.broadcast_to(nominal.leader_velocity_enu_mps, (len(scn.uavs), 3))
    if scn.sensing.fusion_model == "absolute":
        if len(scn.uavs) < 3:
            return float("inf")
        o = predict_state(np.asarray(obstacle_state, dtype=np.float64), dt_s)
        return float(fc.eps_p(fc.crlb_absolute(o[:3], o[3:], nominal.targets_enu_m, vel,
                                               state.range_var_m2, state.rate_var_m2ps2)))
    return float(fc.predicted_eps_p(obstacle_state, dt_s, nominal.targets_enu_m, vel,
                                    state.range_var_m2, state.rate_var_m2ps2))


def is_threat(scn: Scenario, estimate: ObstacleEstimate, nominal: FormationTargets) -> bool:
    """VFEO gating ``"threat"``: the estimated obstacle closes on the leader and its predicted closest
    approach to the leader (straight lines) is within ``r_f + r_s + threat_margin_m``."""
    d0 = estimate.position_enu_m - nominal.leader_position_enu_m
    w = estimate.velocity_enu_mps - nominal.leader_velocity_enu_mps
    closing = float(np.dot(d0, w)) < 0.0
    dmin, _ = closest_approach(d0, w, 1e6)
    return closing and float(dmin) <= scn.radius_m + scn.r_s_m + scn.vfeo.threat_margin_m


def formation_max_speed_mps(scn: Scenario) -> float:
    """The speed limit VFEO plans with: ``scn.max_speed_mps`` (paper kinematics) or the fixed-wing
    envelope's maximum airspeed (``follower.dynamics = "fixedwing"``), m/s."""
    if scn.follower.dynamics == "paper":
        return float(scn.max_speed_mps)
    return float(FixedWingDynamics().env.max_airspeed_mps)
