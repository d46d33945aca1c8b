"""Fast in-process mission runner: the whole pipeline of Sections II-V, one cycle at a time.

No MAVLink, no Zenoh, one process; the per-cycle stages are the pure functions of
:mod:`companion.pipeline`, the very ones the companion, MUAV and world processes call. Each
cycle ``k`` (time ``t_k``, period ``dt_s``):

1. world (truth; :mod:`sitl.scene`): active obstacles and, every ``sensing.period_s``, each UAV's
   echo (eq. 26/31; complex64, noise ``seeds.stream(seed, "echo", k)`` as in the world process);
2. sense (:func:`companion.pipeline.sense.sense`) per UAV -> reports; fuse and track
   (:mod:`companion.pipeline.track`): TWLS fixes with the eq. (17) prediction as prior, tracks
   created from fixes, dropped on their own evidence (timeout, uncertainty limit), never from truth;
3. plan (:func:`companion.pipeline.plan.plan_targets`): VFTs of ``t_{k+1}`` (eq. 10-12) and the
   VFEO decision (eq. 56-59);
4. guide: the path follower (:mod:`companion.pipeline.followers`) -> v3, then VFEO velocity,
   avoidance and N-HSF (:func:`companion.pipeline.guide.guide`);
5. the vehicle: ``paper`` (Section VI-A: ``u(k+1) = u(k) + v dt``, ``|v| <= 78 m/s``, the AWPF
   training dynamics) or ``fixedwing`` (eq. 7-9 -> bank / load factor / thrust saturated to the
   envelope -> eq. 1-6 RK4, ``companion.awpf.fixedwing``).

All randomness comes from the scenario's ``seed`` through :mod:`companion.seeds`. Assumptions
shared with the paper: a single point target per echo with the world's association label
(label-free sensing replaces it), navigation states exact unless the scenario's ``[environment]``
has navigation errors or wind (issue 15, :mod:`sitl.mission.weather_dynamics`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm import tqdm

from companion import events as ev
from companion import kinetics as K
from companion.awpf.env import clip_norm
from companion.awpf.fixedwing import (
    FixedWingDynamics,
    level_priority_bank_limit,
    velocity_loop_accel,
)
from companion.pipeline.followers import (  # noqa: F401
    DEADBEAT_HORIZON_S,
    DeadbeatFollower,
    Follower,
    PolicyFollower,
    follow,
    make_follower,
)
from companion.pipeline.guide import guide  # noqa: F401
from companion.pipeline.plan import (  # noqa: F401
    is_threat,
    nominal_targets,
    plan_targets,
    with_altitude_offsets,
)
from companion.pipeline.track import TrackEvent, update_tracks  # noqa: F401
from companion.pipeline.types import (  # noqa: F401
    GuidanceResult,
    MissionState,
    PlanResult,
    Track,
)
from companion.scenario import Scenario
from sitl.mission.cycle import (  # noqa: F401  (SensingResult, sense_and_track: re-exported)
    SensingResult,
    make_pipeline,
    next_targets,
    pipeline_cycle,
    sense_and_track,
)
from companion.pipeline.track_labelfree import TrackerMemory, coast_labelfree, pipeline_tracks
from sitl.mission.labelfree import labelfree_scan_event, record_tracks
from sitl.mission.record import RecordBuilder
from sitl.mission.weather_dynamics import NavigationLayer, WindDynamics, air_data
from companion.guidance.air_leader import AirLeaderPath, advance_leader
from companion.guidance.wind import FormationWind
from sitl.scene import (  # noqa: F401
    ObstacleTruth,
    echo_rng,
    formation_echoes,
    obstacle_truth,
)


# =========================================================================== the vehicle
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
        self._dyn = FixedWingDynamics()
        self.env = self._dyn.env
        self.params = self._dyn.params
        self.max_speed_mps = float(self.env.max_airspeed_mps)

    def initial(self, pos, vel):
        return K.state_from_velocity(pos, vel)

    def step(self, pos, vel, dyn_state, v_cmd, dt_s: float) -> DynamicsResult:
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
    dyn = PaperKinematics(scn.max_speed_mps) if scn.follower.dynamics == "paper" else FixedWingKinematics()
    if scn.environment.wind_speed_mps > 0.0 or scn.environment.wind_up_mps != 0.0 or scn.environment.has_gust:
        dyn = WindDynamics(dyn, scn.environment)      # issue 15 (no Dryden turbulence in-process)
    return dyn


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
    """Fly ``scn`` and return a :class:`sitl.mission.record.MissionRecord`: per cycle the shared
    :func:`sitl.mission.cycle.pipeline_cycle`, then the vehicle's step."""
    pl = make_pipeline(scn, follower, leader_path)
    dynamics = make_dynamics(scn)
    state = initial_state(scn, pl.leader_path, dynamics)
    builder = RecordBuilder(scn, pl.leader_path, follower_name=getattr(pl.follower, "name",
                                                                       type(pl.follower).__name__))
    names = pl.names
    variances: dict[int, tuple[float, float]] = {}
    t0 = time.perf_counter()
    steps = range(scn.n_steps)
    if progress:
        steps = tqdm(steps, desc=f"mission {scn.name}", unit="cycle")
    plan = None
    prev_active = np.zeros(len(scn.uavs), dtype=bool)
    nav = NavigationLayer(scn.environment, scn.seed, scn.uav_ids) if scn.environment.has_navigation_error else None
    air_leader = isinstance(pl.leader_path, AirLeaderPath)
    fwind = FormationWind()
    for k in steps:
        est = nav.estimate(k * scn.dt_s, state.position_enu_m, state.velocity_enu_mps) if nav is not None else None
        if air_leader:      # issue 15: the MUAV's call on the cycle's air data (recorded: the replay's input)
            vg = state.velocity_enu_mps if est is None else est[1]
            air = air_data(dynamics, k * scn.dt_s, state.velocity_enu_mps, vg)
            builder.air_data(k, air)
            advance_leader(pl.leader_path, fwind, k * scn.dt_s, air)
        out = pipeline_cycle(pl, k, state, plan, variances, nav=est)
        t, plan, g = out.time_s, out.plan, out.guidance
        for e in out.events:
            builder.event(**e.as_dict(names))
        if out.planned:
            if plan.error:
                builder.add(ev.VfeoError(t, plan.error))
            if plan.vfeo_triggered or plan.rejected:
                builder.add((ev.VfeoRejected if plan.rejected else ev.Vfeo)(
                    t, _track_name(pl, names, plan.obstacle_index), plan.predicted_eps_p_m, plan.vfeo_eps_p_m))
        state = out.state
        dyn = dynamics.step(state.position_enu_m, state.velocity_enu_mps, state.dyn_state, g.v_cmd_enu_mps, scn.dt_s)
        rec_tracks = out.tracks
        if pl.labelfree is not None:            # issue 14: metrics view of the label-free tracks (truth side)
            rec_tracks = labelfree_scan_event(builder, out, state.position_enu_m)
        builder.cycle(k, t, state, out.truths, out.sensing, rec_tracks, plan if out.planned else None, g, dyn)
        _log_transitions(builder, scn, t, prev_active, g.avoid_active)
        prev_active = g.avoid_active
        state = MissionState(step=k + 1, time_s=(k + 1) * scn.dt_s, position_enu_m=dyn.position_enu_m,
                             velocity_enu_mps=dyn.velocity_enu_mps, dyn_state=dyn.dyn_state,
                             targets=next_targets(pl, k, plan), tracks=out.tracks, tracker=state.tracker,
                             range_var_m2=state.range_var_m2, rate_var_m2ps2=state.rate_var_m2ps2)
    t_end = scn.n_steps * scn.dt_s
    truths = obstacle_truth(scn, t_end)
    if pl.labelfree is not None:
        tracks, tev = pipeline_tracks(coast_labelfree(state.tracker or TrackerMemory(), t_end, pl.labelfree)), []
        tracks = record_tracks(tracks, truths)[0]
    else:
        tracks, tev = update_tracks(state.tracks, {}, t_end, scn.sensing)
    for e in tev:
        builder.event(**e.as_dict(names))
    builder.final(scn.n_steps, t_end, replace(state, tracks=tracks), truths, tracks)
    return builder.build(wall_s=time.perf_counter() - t0)


def _track_name(pl, names, index: int) -> str:
    """The obstacle's name (labelled sensing) or the label-free tracker's id ``T<n>``."""
    if pl.labelfree is not None:
        return f"T{index}"
    return names[index] if 0 <= index < len(names) else str(index)


def _log_transitions(builder, scn: Scenario, t: float, prev_active, active) -> None:
    """Events: avoidance start / end per UAV (track events come from the track stage)."""
    for i in np.flatnonzero(active & ~prev_active):
        builder.add(ev.AvoidStart(t, int(scn.uav_ids[i])))
    for i in np.flatnonzero(prev_active & ~active):
        builder.add(ev.AvoidEnd(t, int(scn.uav_ids[i])))
