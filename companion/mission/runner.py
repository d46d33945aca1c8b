"""Fast in-process mission runner: the whole pipeline of Sections II-V, one cycle at a time.

No MAVLink, no Zenoh: the pure per-cycle functions below are what the
multi-process mission calls too (the MUAV process runs :func:`sense_obstacle`'s
fusion half, :func:`plan_targets`, the UAV processes :func:`follow` and
:func:`guide`). Each cycle ``k`` (time ``t_k``, period ``dt_s``):

1. truth: active obstacles (:func:`obstacle_truth`);
2. every ``sensing.period_s``: per-UAV echo synthesis (``sitl.echo``, eq. 26/31)
   and range / range-rate estimation (``companion.isac.estimators``) ->
   :class:`~companion.records.RangeDopplerReport` (UAVs outside the unambiguous
   region or below the detection SNR drop out) -> TWLS fusion with the eq. (17)
   prediction as prior (``companion.fusion.twls.fuse_reports``; covariance = CRLB,
   eq. 48-55) -> the obstacle track; between reports the track is predicted with
   eq. (17) and its covariance grows (``Sigma_v`` = ``sensing.accel_var_m2ps4``);
3. VFTs of ``t_{k+1}`` (eq. 10-12) and the VFEO decision (eq. 56-59,
   ``companion.fusion.vfeo.plan_formation``): predicted ``eps_P(k+1) > zeta`` ->
   optimal positions on the circle;
4. AWPF (shipped actor, :class:`PolicyFollower`) or the analytic
   :class:`DeadbeatFollower` -> v3;
5. VFEO velocity v2 (``vfeo.mode = "velocity"``: ``(u*_i(k+1) - u_i(k)) / dt``; the
   position task has full rank, so its null space is empty and v3 is dropped for
   those UAVs) or VFTs only (``"vft"``: v2 = 0, the optimal positions are the VFTs);
6. avoidance + N-HSF per tracked obstacle (:func:`companion.mission.guidance.nhsf_step`);
7. ``alpha = (v(k+1) - v(k)) / dt`` and the dynamics: ``paper`` (Section VI-A:
   ``u(k+1) = u(k) + v dt``, ``|v| <= 78 m/s``, the AWPF training dynamics) or
   ``fixedwing`` (eq. 7-9 -> bank / load factor / thrust saturated to the
   envelope -> eq. 1-6 RK4, ``companion.awpf.fixedwing``; guidance at 10 Hz).

All randomness comes from one ``numpy.random.Generator`` seeded by the scenario's
``seed``: same seed, same mission. Assumptions shared with the paper: a single
point target per echo (one channel per obstacle and UAV; data association is
given), GPS/INS states exact.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from companion.awpf.env import DEFAULT_LOOKAHEAD_S, clip_norm
from companion.fusion import formation_crlb as fc
from companion.fusion import vft
from companion.fusion.obstacle import POS, VEL, predict_estimate
from companion.fusion.twls import fuse_reports
from companion.fusion.vfeo import plan_formation
from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import estimate_arrays, to_report
from companion.isac.snr import SNR_DB_LIMITS, FixedSnr, RadarEquationSnr
from companion.mission.guidance import deconflict, nhsf_step
from companion.records import FormationTargets, ObstacleEstimate, RangeDopplerReport, UavState
from companion.scenario import Scenario
from sitl.echo import synthesize_channel

#: Fraction of the unambiguous range / range-rate region used (UAVs outside drop out).
REGION_MARGIN: float = 0.98


# =========================================================================== typed per-cycle records
@dataclass(frozen=True)
class ObstacleTruth:
    """Ground truth of one active obstacle at one instant (ENU m, m/s)."""

    index: int
    name: str
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    radius_m: float


@dataclass(frozen=True)
class SensingResult:
    """One sensing instant for one obstacle: the reports, how many UAVs dropped out, the fix."""

    reports: tuple[RangeDopplerReport, ...]
    dropped: int
    estimate: ObstacleEstimate | None       #: fused fix (None: no fix this instant)
    eps_p_m: float                          #: eq. (56) of the fix (CRLB at the estimate)
    method: str


@dataclass(frozen=True)
class PlanResult:
    """VFTs for ``t_{k+1}`` and the VFEO decision."""

    nominal: FormationTargets               #: uniform VFTs (eq. 10-12)
    targets: FormationTargets               #: what the MUAV sends (VFEO's or the nominal)
    predicted_eps_p_m: float                #: eq. (56) at k+1 for the nominal VFTs (nan: no track)
    vfeo_triggered: bool
    vfeo_eps_p_m: float                     #: eq. (56) at k+1 at VFEO's optimum (nan if not run)
    obstacle_index: int                     #: obstacle that drove the decision (-1: none)
    error: str = ""                         #: VFEO solver failure (nominal VFTs kept)
    rejected: bool = False                  #: VFEO ran but its optimum was not better than the nominal
                                            #: VFTs (``vfeo.reject_worse``): nominal VFTs kept


@dataclass(frozen=True)
class GuidanceResult:
    """Velocities of one cycle (``[P, 3]`` ENU m/s) and flags ``[P]``."""

    v_path_enu_mps: np.ndarray              #: v3 (AWPF)
    v_sense_enu_mps: np.ndarray             #: v2 (VFEO)
    v_cmd_enu_mps: np.ndarray               #: fused v (eq. 63), before the dynamics' limits
    avoid_active: np.ndarray                #: [P] bool, any obstacle
    predicted_min_distance_m: np.ndarray    #: [P], nearest obstacle, coming cycle


@dataclass(frozen=True)
class Track:
    """The MUAV's belief about one obstacle (last fix or its eq. 17 prediction)."""

    index: int
    estimate: ObstacleEstimate
    last_fix_s: float


@dataclass(frozen=True)
class MissionState:
    """Everything that carries from one cycle to the next."""

    step: int
    time_s: float
    position_enu_m: np.ndarray              #: [P, 3]
    velocity_enu_mps: np.ndarray            #: [P, 3]
    dyn_state: np.ndarray | None            #: [P, 6] point-mass state (fixedwing) or None
    targets: FormationTargets               #: VFTs valid at time_s
    tracks: tuple[Track, ...] = ()
    range_var_m2: np.ndarray | None = None  #: [P] last per-UAV variances (for VFEO)
    rate_var_m2ps2: np.ndarray | None = None


# =========================================================================== followers (v3)
class Follower(Protocol):
    def __call__(self, pos, vel, vft_now, vft_ahead, leader_vel) -> np.ndarray: ...


#: Horizon of the deadbeat follower per dynamics, s (None: one control cycle).
DEADBEAT_HORIZON_S = {"paper": None, "fixedwing": 2.0}


class DeadbeatFollower:
    """Analytic stand-in for AWPF: ``v = (u_ie(t + L) - u) / L`` (clipped by the dynamics).

    Not the paper's algorithm: used by the tests (no torch) and as the ideal reference."""

    def __init__(self, lookahead_s: float) -> None:
        if not (np.isfinite(lookahead_s) and lookahead_s > 0):
            raise ValueError(f"DeadbeatFollower: lookahead_s must be > 0, got {lookahead_s}")
        self.lookahead_s = float(lookahead_s)
        self.name = "deadbeat"

    def __call__(self, pos, vel, vft_now, vft_ahead, leader_vel) -> np.ndarray:
        return (np.asarray(vft_ahead) - np.asarray(pos)) / self.lookahead_s


class PolicyFollower:
    """AWPF actor (``companion.awpf.policy``) on the observation the trainer used
    (``companion.awpf.observation.training_observation``: VFT slot = ``u_ie(t + L)`` with the policy's
    look-ahead ``L``, ``e_d`` slot = ``|u_ie(t) - u|``, clipped).

    ``track_frame_deg`` (None: off): rotate the horizontal plane about the formation centre so that
    the leader's track is this angle, rotate the command back. ``speed_frame_mps`` (0: off): add
    ``c = (speed_frame_mps - |v_l,h|) t_hat`` to the UAV and leader velocities (a frame moving along
    the track, in which the leader flies ``speed_frame_mps``; the look-ahead VFT moves by ``c L``)
    and subtract it from the command.
    Both are exact symmetries of the windless ``paper`` kinematics (below the speed limit)."""

    def __init__(self, act_fn, name: str, lookahead_s: float = 0.0, track_frame_deg: float | None = None,
                 speed_frame_mps: float = 0.0) -> None:
        self.act_fn = act_fn
        self.name = name
        self.lookahead_s = float(lookahead_s)
        self.track_frame_deg = track_frame_deg
        self.speed_frame_mps = float(speed_frame_mps)
        if not (np.isfinite(self.speed_frame_mps) and self.speed_frame_mps >= 0):
            raise ValueError(f"PolicyFollower: speed_frame_mps must be >= 0, got {speed_frame_mps}")

    def __call__(self, pos, vel, vft_now, vft_ahead, leader_vel) -> np.ndarray:
        from companion.awpf.observation import training_observation

        pos, vel = np.asarray(pos, dtype=np.float64), np.asarray(vel, dtype=np.float64)
        vft_now, vft_ahead = np.asarray(vft_now, dtype=np.float64), np.asarray(vft_ahead, dtype=np.float64)
        lv = np.asarray(leader_vel, dtype=np.float64)
        rot = None
        if self.track_frame_deg is not None and np.hypot(lv[0], lv[1]) > 1e-6:
            # rotate the horizontal plane about the formation centre so that the leader's track is
            # track_frame_deg: the kinematics are isotropic, so the command rotates back exactly
            psi = np.deg2rad(self.track_frame_deg) - np.arctan2(lv[1], lv[0])
            c, s_ = np.cos(psi), np.sin(psi)
            rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
            o = vft_now.mean(axis=0)
            pos, vft_now, vft_ahead = ((x - o) @ rot.T + o for x in (pos, vft_now, vft_ahead))
            vel, lv = vel @ rot.T, lv @ rot.T
        boost = np.zeros(3)
        vh = float(np.hypot(lv[0], lv[1]))
        if self.speed_frame_mps > 0 and vh > 1e-6:
            boost = (self.speed_frame_mps - vh) * np.array([lv[0] / vh, lv[1] / vh, 0.0])
            # the frame x' = x + c (t' - t): a VFT L s ahead appears shifted by c L
            vel, lv, vft_ahead = vel + boost, lv + boost, vft_ahead + boost * self.lookahead_s
        obs = training_observation(pos, vel, vft_now, vft_ahead, lv)
        v = np.asarray(self.act_fn(obs), dtype=np.float64) - boost
        return v if rot is None else v @ rot      # rot^-1 = rot^T: v_enu = v' R


def make_follower(scn: Scenario) -> Follower:
    """The scenario's path follower (shipped policy by name, an actor file, or deadbeat).
    A shipped policy is evaluated with ``follower.backend`` (numpy export by default, see
    :mod:`companion.awpf.numpy_actor`); an ``actor_file`` always with torch."""
    fo = scn.follower
    look = DEFAULT_LOOKAHEAD_S[fo.dynamics]
    if fo.kind == "deadbeat":
        h = DEADBEAT_HORIZON_S[fo.dynamics]
        return DeadbeatFollower(scn.dt_s if h is None else h)
    tf = fo.track_frame_deg if fo.track_frame else None
    sf = fo.speed_frame_mps
    if fo.actor_file:
        from pathlib import Path

        from companion.awpf.evaluate import actor_fn
        from companion.awpf.policy import load_actor_file

        return PolicyFollower(actor_fn(load_actor_file(Path(fo.actor_file))), f"file:{fo.actor_file}", look, tf, sf)
    if fo.backend == "numpy":            # the .npz export: no torch import (companion processes)
        from companion.awpf.numpy_actor import load_numpy_policy as load_policy
    else:
        from companion.awpf.policy import load_policy

    pol = load_policy(fo.policy_name)
    if pol.dynamics != fo.dynamics:
        raise ValueError(f"policy {fo.policy_name!r} was trained for dynamics {pol.dynamics!r}, "
                         f"the scenario flies {fo.dynamics!r}")
    return PolicyFollower(pol.act, f"shipped:{fo.policy_name}", float(getattr(pol, "lookahead_s", look)), tf, sf)


# =========================================================================== 1. truth
def obstacle_truth(scn: Scenario, time_s: float) -> tuple[ObstacleTruth, ...]:
    """Active obstacles at ``time_s``."""
    return tuple(ObstacleTruth(i, o.name, o.position_at(time_s), np.asarray(o.velocity_enu_mps, dtype=np.float64),
                               o.radius_m)
                 for i, o in enumerate(scn.obstacles) if o.active(time_s))


# =========================================================================== 2. sensing
def snr_model(scn: Scenario, config: DmrsConfig):
    """The scenario's SNR model (``fixed`` Table 1 or the radar equation)."""
    if scn.sensing.snr_model == "fixed":
        return FixedSnr(scn.sensing.snr_db)
    return RadarEquationSnr.for_config(config, rcs_m2=scn.sensing.rcs_m2)


def sense_obstacle(scn: Scenario, config: DmrsConfig, uav_ids, pos, vel, time_s: float, truth: ObstacleTruth,
                   prior: ObstacleEstimate | None, rng: np.random.Generator) -> SensingResult:
    """Echo synthesis -> per-UAV estimation -> reports -> TWLS fusion (eq. 26-47) for one obstacle."""
    d = truth.position_enu_m[None, :] - pos
    rng_m = np.linalg.norm(d, axis=1)
    rate = np.einsum("pi,pi->p", d, truth.velocity_enu_mps[None, :] - vel) / np.maximum(rng_m, 1e-9)
    rlo, rhi = config.range_limits_m
    vlo, vhi = config.range_rate_limits_mps
    ok = (rng_m < REGION_MARGIN * rhi) & (rng_m > 0.0) & (np.abs(rate) < REGION_MARGIN * vhi)
    sm = snr_model(scn, config)
    snr = np.clip(sm.snr_db(np.maximum(rng_m, 1.0)), SNR_DB_LIMITS[0], SNR_DB_LIMITS[1])
    reports: list[RangeDopplerReport] = []
    if np.any(ok):
        idx = np.flatnonzero(ok)
        z = synthesize_channel(rng_m[idx], rate[idx], config, snr[idx], rng, convention=scn.sensing.convention)
        est = estimate_arrays(z, config, scn.sensing.estimator, convention=scn.sensing.convention)
        for j, i in enumerate(idx):
            e = est[j]
            if e.snr_db < scn.sensing.min_snr_db:
                continue
            st = UavState(uav_id=int(uav_ids[i]), time_s=time_s, position_enu_m=pos[i], velocity_enu_mps=vel[i])
            reports.append(to_report(e, st))
    # MUAV first (reference sensor of eq. 40-41) when it has a report
    ids = [r.uav_id for r in reports]
    ref = scn.muav_id if scn.muav_id in ids else (ids[0] if ids else None)
    dropped = len(uav_ids) - len(reports)
    if len(reports) < 4:
        return SensingResult(tuple(reports), dropped, None, float("nan"), "none")
    fix, diag = fuse_reports(reports, prior, reference_id=ref, time_s=time_s)
    if fix.status == "unobservable" or not np.all(np.isfinite(fix.covariance)):
        return SensingResult(tuple(reports), dropped, None, float("nan"), diag.method)
    return SensingResult(tuple(reports), dropped, fix, float(fc.eps_p(fix.covariance)), diag.method)


def update_tracks(scn: Scenario, tracks: tuple[Track, ...], time_s: float, truths: tuple[ObstacleTruth, ...],
                  fixes: dict[int, ObstacleEstimate]) -> tuple[Track, ...]:
    """New fixes replace the track; other tracks are predicted to ``time_s`` (eq. 17, growing
    covariance). Tracks of obstacles that are no longer present (no echo) are dropped."""
    present = {t.index for t in truths}
    out = []
    old = {t.index: t for t in tracks}
    for i in sorted(present | set(fixes)):
        if i in fixes:
            out.append(Track(i, fixes[i], time_s))
        elif i in old and i in present and time_s - old[i].last_fix_s <= scn.sensing.track_timeout_s + 1e-9:
            out.append(replace(old[i], estimate=predict_estimate(old[i].estimate, time_s,
                                                                 scn.sensing.accel_var_m2ps4)))
    return tuple(out)


# =========================================================================== 3. VFTs + VFEO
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
        e = float(fc.predicted_eps_p(o, dt, nominal.targets_enu_m,
                                     np.broadcast_to(nominal.leader_velocity_enu_mps, (len(scn.uavs), 3)),
                                     state.range_var_m2, state.rate_var_m2ps2))
        return PlanResult(nominal, nominal, e, False, float("nan"), tr.index)
    try:
        with np.errstate(all="ignore"):
            targets, res, e_plan = plan_formation(tr.estimate, nominal, state.position_enu_m,
                                                  range_var=state.range_var_m2, rate_var=state.rate_var_m2ps2,
                                                  dt_s=dt, zeta_m=scn.vfeo.trigger_threshold_m(scn.zeta_m),
                                                  method=scn.vfeo.method,
                                                  orientation=scn.orientation, r_min_m=scn.r_min_m,
                                                  r_s_m=scn.r_s_m, v_max_mps=v_max_mps)
    except (AttributeError, ValueError, np.linalg.LinAlgError) as exc:   # solver failure: keep the nominal VFTs
        return PlanResult(nominal, nominal, float("nan"), False, float("nan"), tr.index, error=str(exc))
    if res is not None:
        targets = with_altitude_offsets(scn, targets)
    e_vfeo = float("nan") if res is None else float(res.eps_p_m)
    if res is not None and scn.vfeo.reject_worse and not e_vfeo < float(e_plan):
        return PlanResult(nominal, nominal, float(e_plan), False, e_vfeo, tr.index, rejected=True)
    return PlanResult(nominal, targets, float(e_plan), res is not None, e_vfeo, tr.index)


def is_threat(scn: Scenario, estimate: ObstacleEstimate, nominal: FormationTargets) -> bool:
    """VFEO gating ``"threat"``: the estimated obstacle closes on the leader and its predicted closest
    approach to the leader (straight lines) is within ``r_f + r_s + threat_margin_m``."""
    from companion.mission.guidance import closest_approach

    d0 = estimate.position_enu_m - nominal.leader_position_enu_m
    w = estimate.velocity_enu_mps - nominal.leader_velocity_enu_mps
    closing = float(np.dot(d0, w)) < 0.0
    dmin, _ = closest_approach(d0, w, 1e6)
    return closing and float(dmin) <= scn.radius_m + scn.r_s_m + scn.vfeo.threat_margin_m


# =========================================================================== 4-6. guidance
def follow(follower: Follower, pos, vel, targets_now: FormationTargets, leader_path, time_s: float,
           lookahead_s: float, scn: Scenario, vfts_ahead=None) -> np.ndarray:
    """v3 of every UAV (``[P, 3]`` m/s) from the path follower."""
    if vfts_ahead is None:
        vfts_ahead = nominal_targets(scn, leader_path, time_s + lookahead_s).targets_enu_m
    return follower(pos, vel, targets_now.targets_enu_m, vfts_ahead, leader_path.velocity(time_s))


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
    # nearest obstacle last, so that its projection is the one the command ends with
    order = sorted(tracks, key=lambda t: -float(np.min(np.linalg.norm(pos - t.estimate.position_enu_m, axis=1))))

    def obstacle_pass(v):
        nonlocal active, dmin
        for tr in (order if av.enabled else ()):
            est = tr.estimate
            sig = float(np.sqrt(max(np.max(np.linalg.eigvalsh(est.covariance[POS, POS])), 0.0)))
            rs = scn.r_s_m + min(av.margin_sigma * (sig if np.isfinite(sig) else np.inf), av.max_margin_m)
            res = nhsf_step(v, np.zeros((P, 3)), pos, est.position_enu_m, est.velocity_enu_mps, safety_radius_m=rs,
                            gain_per_s=av.gain_per_s, dt_s=dt_s, k1=av.k1, k2=1.0, projection=av.projection,
                            trigger=av.trigger, obstacle_feedforward=av.obstacle_feedforward,
                            horizon_s=av.horizon_s)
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


# =========================================================================== 7. dynamics
@dataclass(frozen=True)
class DynamicsResult:
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    dyn_state: np.ndarray | None
    accel_cmd_enu_mps2: np.ndarray          #: (v_next - v) / dt, before limits
    bank_rad: np.ndarray                    #: [P] applied (nan for 'paper')
    load_factor: np.ndarray
    thrust_n: np.ndarray
    saturated: np.ndarray                   #: [P] bool


class PaperKinematics:
    """Section VI-A: ``v(k+1) = clip(v_cmd, 78 m/s)``, ``u(k+1) = u(k) + v(k+1) dt`` (AWPF training dynamics)."""

    def __init__(self, max_speed_mps: float) -> None:
        self.max_speed_mps = float(max_speed_mps)

    def initial(self, pos, vel):
        return None

    def step(self, pos, vel, dyn_state, v_cmd, dt_s: float) -> DynamicsResult:
        accel = (v_cmd - vel) / dt_s
        v_new = clip_norm(v_cmd, self.max_speed_mps)
        sat = np.linalg.norm(v_cmd, axis=1) > self.max_speed_mps + 1e-9
        nan = np.full(pos.shape[0], np.nan)
        return DynamicsResult(pos + v_new * dt_s, v_new, None, accel, nan, nan, nan, sat)


class FixedWingKinematics:
    """Eq. (1)-(9) point mass in the envelope, the AWPF ``fixedwing`` training dynamics made pure:
    velocity saturation, velocity loop -> acceleration, eq. (7)-(9) -> controls saturated to the
    envelope (bank, load factor incl. stall, thrust), RK4 (``companion.awpf.fixedwing``)."""

    def __init__(self) -> None:
        from companion.awpf.fixedwing import FixedWingDynamics

        self._dyn = FixedWingDynamics()
        self.env = self._dyn.env
        self.params = self._dyn.params
        self.max_speed_mps = float(self.env.max_airspeed_mps)

    def initial(self, pos, vel):
        from companion import kinetics as K

        return K.state_from_velocity(pos, vel)

    def step(self, pos, vel, dyn_state, v_cmd, dt_s: float) -> DynamicsResult:
        from companion import kinetics as K
        from companion.awpf.fixedwing import level_priority_bank_limit, velocity_loop_accel

        d = self._dyn
        d.x = np.array(dyn_state, dtype=np.float64)
        v_sat, vclip = d.saturate_velocity(v_cmd)
        accel = velocity_loop_accel(v_sat, vel)
        V, gam, chi = d.x[:, K.AIRSPEED_MPS], d.x[:, K.GAMMA_RAD], d.x[:, K.CHI_RAD]
        raw = K.accel_to_controls(accel, V, gam, chi, self.params)
        u = K.saturate_controls(level_priority_bank_limit(raw, V, self.env, self.params), V, self.env)
        cclip = np.any(np.abs(raw.as_array() - u.as_array()) > 1e-9, axis=-1)
        x = K.rk4_step(d.x, u, dt_s, self.params)
        x[:, K.GAMMA_RAD] = np.clip(x[:, K.GAMMA_RAD], -1.2, 1.2)
        return DynamicsResult(x[:, K.POSITION].copy(), K.velocity_enu(x), x, (v_cmd - vel) / dt_s,
                              np.asarray(u.bank_rad), np.asarray(u.load_factor), np.asarray(u.thrust_n),
                              vclip | cclip)


def make_dynamics(scn: Scenario):
    return PaperKinematics(scn.max_speed_mps) if scn.follower.dynamics == "paper" else FixedWingKinematics()


# =========================================================================== the loop
@dataclass
class MissionLog:
    """Per-cycle outputs collected by :func:`run_mission` (turned into a MissionRecord)."""

    cycles: list = field(default_factory=list)
    events: list = field(default_factory=list)


def initial_state(scn: Scenario, leader_path, dynamics) -> MissionState:
    pos = np.array([u.start_enu_m for u in scn.uavs], dtype=np.float64)
    vel = np.array([u.start_vel_enu_mps for u in scn.uavs], dtype=np.float64)
    return MissionState(step=0, time_s=0.0, position_enu_m=pos, velocity_enu_mps=vel,
                        dyn_state=dynamics.initial(pos, vel), targets=nominal_targets(scn, leader_path, 0.0))


def run_mission(scn: Scenario, *, follower: Follower | None = None, leader_path=None, progress: bool = False):
    """Fly ``scn`` and return a :class:`companion.mission.record.MissionRecord`."""
    from companion.mission.record import RecordBuilder

    rng = np.random.default_rng(scn.seed)
    leader_path = leader_path if leader_path is not None else scn.leader.path(scn.duration_s + 5.0)
    follower = follower if follower is not None else make_follower(scn)
    dynamics = make_dynamics(scn)
    config = DmrsConfig.paper_table1()
    look = float(getattr(follower, "lookahead_s", DEFAULT_LOOKAHEAD_S[scn.follower.dynamics]))
    sense_every = int(round(scn.sensing.period_s / scn.dt_s))
    plan_dt = scn.sensing.period_s
    state = initial_state(scn, leader_path, dynamics)
    builder = RecordBuilder(scn, leader_path, follower_name=getattr(follower, "name", type(follower).__name__))
    t0 = time.perf_counter()
    steps = range(scn.n_steps)
    if progress:
        from tqdm import tqdm
        steps = tqdm(steps, desc=f"mission {scn.name}", unit="cycle")
    plan = None
    prev_active = np.zeros(len(scn.uavs), dtype=bool)
    for k in steps:
        t = k * scn.dt_s
        truths = obstacle_truth(scn, t)
        fixes: dict[int, ObstacleEstimate] = {}
        sensing: dict[int, SensingResult] = {}
        rv, vv = state.range_var_m2, state.rate_var_m2ps2
        if k % sense_every == 0:
            old = {tr.index: tr for tr in state.tracks}
            for tru in truths:
                prior = (predict_estimate(old[tru.index].estimate, t, scn.sensing.accel_var_m2ps4)
                         if tru.index in old else None)
                sr = sense_obstacle(scn, config, scn.uav_ids, state.position_enu_m, state.velocity_enu_mps, t, tru,
                                    prior, rng)
                sensing[tru.index] = sr
                if sr.estimate is not None:
                    fixes[tru.index] = sr.estimate
                    rv, vv = _per_uav_variances(scn, sr.reports, rv, vv)
        old_tracks = state.tracks
        tracks = update_tracks(scn, state.tracks, t, truths, fixes)
        state = replace(state, tracks=tracks, range_var_m2=rv, rate_var_m2ps2=vv)
        if k % sense_every == 0:
            plan = plan_targets(scn, leader_path, state, t + plan_dt, dynamics.max_speed_mps)
            if plan.error:
                builder.event("vfeo-error", t, error=plan.error)
            if plan.vfeo_triggered or plan.rejected:
                builder.event("vfeo-rejected" if plan.rejected else "vfeo", t,
                              obstacle=scn.obstacles[plan.obstacle_index].name,
                              predicted_eps_p_m=plan.predicted_eps_p_m, vfeo_eps_p_m=plan.vfeo_eps_p_m)
        vft_ahead = None if plan is None or not plan.vfeo_triggered or scn.vfeo.mode != "vft" else \
            plan.targets.targets_enu_m
        v3 = follow(follower, state.position_enu_m, state.velocity_enu_mps, state.targets, leader_path, t, look, scn,
                    vft_ahead)
        g = guide(scn, state.position_enu_m, state.velocity_enu_mps, v3, plan, tracks, scn.dt_s, t)
        dyn = dynamics.step(state.position_enu_m, state.velocity_enu_mps, state.dyn_state, g.v_cmd_enu_mps, scn.dt_s)
        builder.cycle(k, t, state, truths, sensing, tracks, plan if k % sense_every == 0 else None, g, dyn)
        _log_transitions(builder, scn, t, prev_active, g.avoid_active, old_tracks, tracks)
        prev_active = g.avoid_active
        t_next = (k + 1) * scn.dt_s
        if (k + 1) % sense_every == 0 and plan is not None:
            next_targets = plan.targets if plan.vfeo_triggered else nominal_targets(scn, leader_path, t_next)
        else:
            next_targets = nominal_targets(scn, leader_path, t_next)
        state = MissionState(step=k + 1, time_s=t_next, position_enu_m=dyn.position_enu_m,
                             velocity_enu_mps=dyn.velocity_enu_mps, dyn_state=dyn.dyn_state, targets=next_targets,
                             tracks=tracks, range_var_m2=rv, rate_var_m2ps2=vv)
    t_end = scn.n_steps * scn.dt_s
    truths = obstacle_truth(scn, t_end)
    tracks = update_tracks(scn, state.tracks, t_end, truths, {})
    builder.final(scn.n_steps, t_end, replace(state, tracks=tracks), truths, tracks)
    return builder.build(wall_s=time.perf_counter() - t0)


def _log_transitions(builder, scn: Scenario, t: float, prev_active, active, old_tracks, new_tracks) -> None:
    """Events: avoidance start / end per UAV, obstacle track acquired / lost."""
    for i in np.flatnonzero(active & ~prev_active):
        builder.event("avoid-start", t, uav_id=int(scn.uav_ids[i]))
    for i in np.flatnonzero(prev_active & ~active):
        builder.event("avoid-end", t, uav_id=int(scn.uav_ids[i]))
    old = {tr.index for tr in old_tracks}
    new = {tr.index for tr in new_tracks}
    for i in sorted(new - old):
        builder.event("track-new", t, obstacle=scn.obstacles[i].name)
    for i in sorted(old - new):
        builder.event("track-lost", t, obstacle=scn.obstacles[i].name)


def _per_uav_variances(scn: Scenario, reports, rv, vv):
    """Per-UAV range / rate variances (``[P]``) for VFEO: each reporting UAV's own, the others
    the CRLB at the scenario SNR (or their previous value)."""
    P = len(scn.uavs)
    r0, v0 = range_rate_crlb(None, scn.sensing.snr_db)
    rv = np.full(P, float(r0)) if rv is None else np.array(rv, dtype=np.float64)
    vv = np.full(P, float(v0)) if vv is None else np.array(vv, dtype=np.float64)
    ids = list(scn.uav_ids)
    for r in reports:
        i = ids.index(r.uav_id)
        rv[i] = r.range_var_m2
        vv[i] = r.range_rate_var_m2ps2
    return rv, vv
