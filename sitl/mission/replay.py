"""Replay: the in-process pipeline on the UAV states a mesh mission recorded, instead of its own
dynamics (the in-process versus mesh identity check, issue 11 item 2).

Per cycle ``k`` the positions / velocities ``[P, 3]`` are the STATE(k) messages as the world
recorded them (``uav_pos_enu_m`` / ``uav_vel_enu_mps`` of the run record: the very values every
process received, float64 on the wire); everything else is :func:`sitl.mission.cycle.pipeline_cycle`,
the function :func:`sitl.mission.runner.run_mission` calls: the world's echoes with the same seed
stream, sense, group / fuse / track, plan, the follower and guide. Same inputs, same pure calls:
the outputs must equal what the MUAV published (tracks, VFTs NOW / AHEAD / PLAN) and every
companion commanded (its row of the formation's velocity command), cycle by cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.guidance.air_leader import AirLeaderPath, advance_leader
from companion.guidance.wind import FormationWind
from companion.muav_labelfree import LF_ROWS, LF_SLOTS
from companion.pipeline.followers import Follower
from companion.pipeline.plan import nominal_targets
from companion.pipeline.types import MissionState
from companion.scenario import Scenario
from sitl.mission.cycle import CycleOutput, make_pipeline, next_targets, pipeline_cycle


@dataclass(frozen=True)
class ReplayArrays:
    """The replay's outputs in the layout of the mesh run record (``T`` cycles, ``P`` UAVs,
    ``O`` obstacles, scenario order; NaN where a label is untracked or a slot not planned)."""

    time_s: np.ndarray              #: [T] s
    vft_enu_m: np.ndarray           #: [T, P, 3] VFTs NOW (valid at t_k), ENU m
    vft_ahead_enu_m: np.ndarray     #: [T, P, 3] VFTs AHEAD (the follower's look-ahead target), ENU m
    vft_plan_enu_m: np.ndarray      #: [T, P, 3] PLAN (for t_k + sensing period; sensing cycles), ENU m
    vfeo_triggered: np.ndarray      #: [T] bool, the PLAN of the cycle is VFEO's
    track_state_enu: np.ndarray     #: [T, O, 6] track state (ENU m, m/s)
    track_cov: np.ndarray           #: [T, O, 6, 6] its covariance
    track_last_fix_s: np.ndarray    #: [T, O] last fix time, s
    v_cmd_enu_mps: np.ndarray       #: [T, P, 3] every UAV's velocity command (after N-HSF), ENU m/s
    avoid_active: np.ndarray        #: [T, P] bool
    #: issue 14, label-free (else all NaN): the confirmed tracks by the tracker's id, as the MUAV
    #: records them (``companion.muav_labelfree.LF_ROWS``; ``S`` slots in id order)
    lf_track_id: np.ndarray | None = None            #: [T, S]
    lf_track_state_enu: np.ndarray | None = None     #: [T, S, 6]
    lf_track_cov: np.ndarray | None = None           #: [T, S, 6, 6]
    lf_track_last_fix_s: np.ndarray | None = None    #: [T, S]


def replay_states(scn: Scenario, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray, *,
                  follower: Follower | None = None, leader_path=None, airspeed_mps: np.ndarray | None = None,
                  yaw_rad: np.ndarray | None = None) -> list[CycleOutput]:
    """The pipeline's :class:`~sitl.mission.cycle.CycleOutput` of each cycle ``k < T`` on the
    recorded states ``pos_enu_m`` / ``vel_enu_mps`` ``[T, P, 3]`` (ENU m, m/s, scenario UAV order).
    Every UAV must be present in every cycle (a lost UAV changes the formation: not replayed).

    ``[leader] speed_reference = "air"`` (issue 15): the air-mass leader is advanced each cycle with
    :func:`companion.guidance.air_leader.advance_leader` (the MUAV's and the runner's call) on the
    recorded air data ``airspeed_mps`` / ``yaw_rad`` ``[T, P]`` (m/s; NED heading, rad: the record's
    ``uav_airspeed_mps`` / ``uav_yaw_rad``) with ``vel_enu_mps``; without them it raises (a replay on
    the calm ground path would not be the mission's)."""
    pos = np.asarray(pos_enu_m, dtype=np.float64)
    vel = np.asarray(vel_enu_mps, dtype=np.float64)
    P = len(scn.uav_ids)
    if pos.ndim != 3 or pos.shape[1:] != (P, 3) or vel.shape != pos.shape:
        raise ValueError(f"replay_states: states must be [T, {P}, 3], got {pos.shape} / {vel.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise ValueError("replay_states: a UAV is missing (NaN state) in some cycle; only full formations replay")
    pl = make_pipeline(scn, follower, leader_path)
    air = None
    if isinstance(pl.leader_path, AirLeaderPath):
        if airspeed_mps is None or yaw_rad is None:
            raise ValueError("replay_states: an air-mass leader (speed_reference = 'air') needs the recorded "
                             "airspeed_mps and yaw_rad")
        air = (np.asarray(airspeed_mps, dtype=np.float64), np.asarray(yaw_rad, dtype=np.float64))
        if any(x.shape[:2] != pos.shape[:2] for x in air):
            raise ValueError(f"replay_states: airspeed_mps / yaw_rad must be [{pos.shape[0]}, {P}], "
                             f"got {air[0].shape} / {air[1].shape}")
    fwind = FormationWind()
    state = MissionState(step=0, time_s=0.0, position_enu_m=pos[0], velocity_enu_mps=vel[0], dyn_state=None,
                         targets=nominal_targets(scn, pl.leader_path, 0.0))
    variances: dict[int, tuple[float, float]] = {}
    plan = None
    outs: list[CycleOutput] = []
    for k in range(pos.shape[0]):
        state = MissionState(step=k, time_s=k * scn.dt_s, position_enu_m=pos[k], velocity_enu_mps=vel[k],
                             dyn_state=None, targets=state.targets, tracks=state.tracks, tracker=state.tracker,
                             range_var_m2=state.range_var_m2, rate_var_m2ps2=state.rate_var_m2ps2)
        if air is not None:
            advance_leader(pl.leader_path, fwind, k * scn.dt_s,
                           [(vel[k, i], air[0][k, i], air[1][k, i]) for i in range(P)])
        out = pipeline_cycle(pl, k, state, plan, variances)
        outs.append(out)
        plan = out.plan
        state = MissionState(step=k + 1, time_s=(k + 1) * scn.dt_s, position_enu_m=pos[k], velocity_enu_mps=vel[k],
                             dyn_state=None, targets=next_targets(pl, k, plan), tracks=out.tracks,
                             tracker=out.state.tracker, range_var_m2=out.state.range_var_m2, rate_var_m2ps2=out.state.rate_var_m2ps2)
    return outs


def replay_arrays(scn: Scenario, outs: list[CycleOutput]) -> ReplayArrays:
    """:func:`replay_states`'s outputs as arrays in the mesh record's layout."""
    T, P, O = len(outs), len(scn.uav_ids), len(scn.obstacles)
    vp = np.full((T, P, 3), np.nan)
    xs = np.full((T, O, 6), np.nan)
    cov = np.full((T, O, 6, 6), np.nan)
    lf = np.full((T, O), np.nan)
    trig = np.zeros(T, dtype=bool)
    labelfree = scn.sensing.labels == "label-free"
    S = LF_SLOTS
    lid, lxs, lcov, llf = (np.full((T, S) + sh, np.nan) for sh in ((), (6,), (6, 6), ()))
    for k, o in enumerate(outs):
        if o.planned:
            vp[k] = o.plan.targets.targets_enu_m
            trig[k] = o.plan.vfeo_triggered
        if labelfree:
            for i, tr in enumerate(sorted(o.tracks, key=lambda x: x.index)[:S]):
                lid[k, i] = tr.index
                lxs[k, i, :3] = tr.estimate.position_enu_m
                lxs[k, i, 3:] = tr.estimate.velocity_enu_mps
                lcov[k, i] = tr.estimate.covariance
                llf[k, i] = tr.last_fix_s
            continue
        for tr in o.tracks:
            xs[k, tr.index, :3] = tr.estimate.position_enu_m
            xs[k, tr.index, 3:] = tr.estimate.velocity_enu_mps
            cov[k, tr.index] = tr.estimate.covariance
            lf[k, tr.index] = tr.last_fix_s
    return ReplayArrays(
        time_s=np.array([o.time_s for o in outs]),
        vft_enu_m=np.array([o.state.targets.targets_enu_m for o in outs]).reshape(T, P, 3),
        vft_ahead_enu_m=np.array([o.vft_ahead_enu_m for o in outs]).reshape(T, P, 3),
        vft_plan_enu_m=vp, vfeo_triggered=trig, track_state_enu=xs, track_cov=cov, track_last_fix_s=lf,
        v_cmd_enu_mps=np.array([o.guidance.v_cmd_enu_mps for o in outs]).reshape(T, P, 3),
        avoid_active=np.array([o.guidance.avoid_active for o in outs]).reshape(T, P),
        lf_track_id=lid, lf_track_state_enu=lxs, lf_track_cov=lcov, lf_track_last_fix_s=llf)


#: The compared fields: what the MUAV published (VFTS NOW / AHEAD / PLAN, OBSTACLES) and what each
#: companion commanded; names as in the mesh run record (``sitl.mission.mesh_record``).
COMPARED_FIELDS: tuple[str, ...] = ("vft_enu_m", "vft_ahead_enu_m", "vft_plan_enu_m", "vfeo_triggered",
                                    "track_state_enu", "track_cov", "track_last_fix_s", "v_cmd_enu_mps",
                                    "avoid_active")
#: Label-free missions (issue 14): the tracks by the tracker's id instead of by obstacle.
LABELFREE_COMPARED_FIELDS: tuple[str, ...] = ("vft_enu_m", "vft_ahead_enu_m", "vft_plan_enu_m", "vfeo_triggered",
                                              *LF_ROWS, "v_cmd_enu_mps", "avoid_active")


def differences(record, replayed: ReplayArrays, fields: tuple[str, ...] = COMPARED_FIELDS) -> dict[str, list[int]]:
    """``{field: cycles where the mesh record and the replay differ}`` (bitwise: the codec carries
    float64; NaN equals NaN, i.e. the same set of tracks / planned slots). ``record``: a mapping of
    the mesh run record's arrays (``load_run(...)``); cycles beyond the shorter of the two count as
    differing."""
    out: dict[str, list[int]] = {}
    for f in fields:
        a = np.asarray(record[f])
        b = np.asarray(getattr(replayed, f))
        T = min(len(a), len(b))
        same = np.array([np.array_equal(a[k], b[k], equal_nan=a.dtype.kind == "f") for k in range(T)], dtype=bool)
        bad = [int(k) for k in np.flatnonzero(~same)] + list(range(T, max(len(a), len(b))))
        if bad:
            out[f] = bad
    return out
