"""The one ``summarize``: a :class:`MissionSummary` of a run of either producer (:mod:`sitl.mission.schema`).

Used by the launcher (:func:`sitl.mission.mesh_record.write_run` -> ``summary.json``) and by the
runner's writer (:func:`save_run`). Ground truth is read here only through the referee
(:mod:`sitl.referee`) and the schema's truth fields.

Following phase: from the first sample where every present UAV is within
:data:`FOLLOWING_THRESHOLD_M` of its VFT (``following_error_m``: eq. 13 against the assigned VFT,
truth positions). Its mean / p95 use the samples of that phase with no UAV avoiding and no VFEO
event (``vfeo`` events) at the sample, over the present UAVs.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from companion import events as ev
from companion.mesh.lockstep import absence_summary
from sitl import referee
from sitl.mission.metrics import record_motion
from sitl.mission.record import MissionRecord
from sitl.mission.schema import RUN_FORMAT, Run, jsonable, run_from_record
from sitl.mission.status import failsafe_counts, final_status, released_uavs

#: following phase: from the first cycle where every present UAV is within this of its VFT (the paper's 3 m).
FOLLOWING_THRESHOLD_M: float = 3.0
#: issue 8: failsafe event kinds (summary ``failsafe_events``).
FAILSAFE_EVENT_KINDS = frozenset({"autopilot-link-lost", "autopilot-link-restored", "guided-lost", "guided-restored",
                                  "muav-lost", "muav-restored", "vft-hold-expired", "reports-lost",
                                  "reports-restored", "uav-dropped"})
#: event kinds listed (with eps_P before / after) in ``events``
PLAN_EVENT_KINDS = ("vfeo", "vfeo-rejected", "avoid-start", "avoid-end")


@dataclass(frozen=True)
class MissionSummary:
    """What every run reports, runner or mesh (``summary.json``: :meth:`as_dict`). Distances m, times s;
    ``None`` where undefined (no sample, never following, no obstacle ever present)."""

    status: str | None                        #: sitl.mission.status.final_status (ok, collision, uav-lost, ...)
    run_dir: str | None
    kind: str                                 #: "runner" or "mesh"
    scenario: str | None
    seed: int | None
    clock: str | None
    uavs: int
    cycles: int
    duration_s: float | None
    collision: bool                           #: the referee's verdict (sitl.referee)
    collisions: list                          #: collision events {kind, time_s, obstacle, uav_id, distance_m}
    min_obstacle_distance_m: dict             #: obstacle name -> min over UAVs and time (between samples too)
    min_inter_uav_distance_m: float | None    #: whole mission, between samples too
    following_start_s: float | None
    following_error_mean_m: float | None
    following_error_p95_m: float | None
    following_error_max_all_m: float | None
    events: list                              #: vfeo / avoidance events with eps_P before and after
    #: lost processes (launcher) and UAVs released for good (sitl.mission.status.released_uavs)
    lost_uavs: list = field(default_factory=list)
    #: str(uav id) -> cause of the UAVs whose authority ended released (counted in lost_uavs)
    released_uavs: dict = field(default_factory=dict)
    presence_events: list = field(default_factory=list)
    startup_s: float | None = None
    fly_wall_s: float | None = None
    real_time_factor: float | None = None
    late_cycles: int | None = None
    wall_s: float | None = None
    kill: dict | None = None
    mesh_dropped: dict = field(default_factory=dict)
    mesh_absent: dict = field(default_factory=dict)
    faults: dict = field(default_factory=dict)
    failsafe_events: list = field(default_factory=list)
    #: issue 13 item 2: failsafe onsets by kind (sitl.mission.status.FAILSAFE_ONSET_KINDS)
    failsafes: dict = field(default_factory=dict)
    #: one line per thing that went wrong without changing the status (late cycles, catch-ups,
    #: failsafes explained by injected faults); also logged by the launcher
    warnings: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def fault_counts(faults: list[dict]) -> dict[str, int]:
    """``{"<link table> <kind>": count}`` (e.g. ``"zenoh.states loss"``) of fault dicts."""
    out: dict[str, int] = {}
    for e in faults:
        k = f"{str(e['link']).split(' ')[0]} {e['kind']}"
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def _geometry(run: Run, scn):
    """``(collision distance [O, P] m, obstacle motion, sensing period s, duration s)`` from the
    scenario, else the runner record's meta; ``None`` entries where unknown."""
    if scn is not None:
        obs = scn.obstacles
        cd = referee.collision_distance_m([o.radius_m for o in obs], [u.half_span_m for u in scn.uavs])
        motion = referee.ObstacleMotion.of([o.velocity_enu_mps for o in obs] or np.zeros((0, 3)),
                                           [o.appear_s for o in obs], [o.disappear_s for o in obs])
        return cd, motion, float(scn.sensing.period_s), float(scn.duration_s)
    m = run.meta.get("record")
    if m:
        cd = referee.collision_distance_m([o["radius_m"] for o in m["obstacles"]], m["half_span_m"])
        return cd, record_motion(m), None, float(m["duration_s"])
    return None, None, None, None


def _collisions(run: Run, cd, motion) -> list[dict]:
    """The referee's collision events (:class:`companion.events.Collision` dicts, as the world writes
    them): none for a UAV after the sample of its ground impact (terminal, as in the world)."""
    a = run.arrays
    if cd is None:              # no geometry: the world process's verdict (the same referee)
        return [e for e in run.events if e.get("kind") == "collision"]
    if np.ndim(a["uav_pos_enu_m"]) != 3 or not len(a["time_s"]):       # an empty (failed) run
        return []
    names, ids, u, o = a["obstacle_names"], a["uav_ids"], a["uav_pos_enu_m"], a["obstacle_pos_enu_m"]
    d = referee.obstacle_distances(u, o, a["time_s"], motion)
    ground = referee.first_ground_impact(u) if run.kind == "mesh" else np.full(len(ids), len(u))
    return [ev.Collision(float(a["time_s"][k]), str(names[j]), int(ids[p]), float(d[k, j, p])).as_dict()
            for k, j, p in referee.collision_hits(u, o, cd, a["time_s"], motion) if k <= ground[p]]


def _plan_events(run: Run, sense_period_s: float | None) -> list[dict]:
    a, t = run.arrays, run.arrays["time_s"]
    T = len(t)
    dt = float(t[1] - t[0]) if T > 1 else 1.0
    step = int(round((sense_period_s or dt) / dt))
    eps, err = a["obstacle_eps_p_m"], a["obstacle_error_m"]
    out = []
    for e in run.events:
        if e.get("kind") not in PLAN_EVENT_KINDS:
            continue
        x = dict(e)
        k = int(np.argmin(np.abs(t - e["time_s"]))) if T else 0
        k1 = min(k + step, T - 1)
        if T and np.isfinite(eps[k]).any():
            j = int(np.nanargmin(np.where(np.isfinite(eps[k]), eps[k], np.inf)))
            x["eps_p_before_m"] = float(eps[k, j])
            x["eps_p_after_m"] = float(eps[k1, j]) if np.isfinite(eps[k1, j]) else None
            x["error_after_m"] = float(err[k1, j]) if np.isfinite(err[k1, j]) else None
        out.append(x)
    return out


def summarize(run, scn=None) -> MissionSummary:
    """The summary of a :class:`~sitl.mission.schema.Run` (or a runner ``MissionRecord``, or any object
    with the schema's ``arrays`` / ``meta``). ``scn`` (the scenario) gives the collision geometry and
    sensing period; without it a runner run uses its record's meta and a mesh run its world's
    collision events."""
    if not isinstance(run, Run):
        run = run_from_record(run) if isinstance(run, MissionRecord) else Run(run.arrays, run.meta, "mesh")
    a, info, meta = run.arrays, run.meta.get("info", {}), run.meta
    t = a["time_s"]
    T = len(t)
    fe, pres = a["following_error_m"], a["present"]
    with np.errstate(invalid="ignore"):
        ok = np.where(pres, fe < FOLLOWING_THRESHOLD_M, True).all(axis=1) & pres.any(axis=1)
    start = int(np.argmax(ok)) if ok.any() else T
    vfeo_times = {round(e["time_s"], 6) for e in run.events if e.get("kind") == "vfeo"}
    sense = np.array([round(float(x), 6) in vfeo_times for x in t], dtype=bool)
    sel = np.zeros(T, dtype=bool)
    sel[start:] = True
    sel &= ~a["avoid_active"].any(axis=1) & ~sense
    vals = fe[sel][pres[sel]] if sel.any() else np.zeros(0)
    vals = vals[np.isfinite(vals)]
    cd, motion, period, duration = _geometry(run, scn)
    dmin = referee.obstacle_min_distances(a["uav_pos_enu_m"], a["obstacle_pos_enu_m"], t, motion) \
        if np.ndim(a["uav_pos_enu_m"]) == 3 else np.zeros((len(a["obstacle_names"]), 0))
    min_obs = {str(nm): (float(dmin[j].min()) if dmin.shape[1] and np.isfinite(dmin[j]).any() else None)
               for j, nm in enumerate(a["obstacle_names"])}
    inter, _ = referee.inter_uav_min_distance(a["uav_pos_enu_m"], 0)
    collisions = _collisions(run, cd, motion)
    mesh = meta.get("mesh", {})
    faults = fault_counts(meta.get("faults", []))
    fsc = failsafe_counts(run.events)
    released = released_uavs(run.events)
    lost = sorted({int(u) for u in info.get("lost_uavs", [])} | set(released))
    status = final_status(info.get("status"), [*run.events, *collisions], lost,
                          faults_injected=sum(faults.values()))
    return MissionSummary(
        status=status,
        run_dir=info.get("run_dir"), kind=run.kind,
        scenario=meta.get("scenario") if scn is None else scn.name,
        seed=meta.get("seed") if scn is None else scn.seed, clock=info.get("clock"),
        uavs=int(len(a["uav_ids"])), cycles=T, duration_s=duration,
        collision=bool(collisions), collisions=collisions, min_obstacle_distance_m=min_obs,
        min_inter_uav_distance_m=inter if np.isfinite(inter) else None,
        following_start_s=float(t[start]) if start < T else None,
        following_error_mean_m=float(np.mean(vals)) if vals.size else None,
        following_error_p95_m=float(np.percentile(vals, 95)) if vals.size else None,
        following_error_max_all_m=float(np.nanmax(fe)) if np.isfinite(fe).any() else None,
        events=_plan_events(run, period), lost_uavs=lost,
        released_uavs={str(u): c for u, c in released.items()},
        presence_events=info.get("presence_events", []), startup_s=info.get("startup_s"),
        fly_wall_s=info.get("fly_wall_s"), real_time_factor=info.get("real_time_factor"),
        late_cycles=info.get("late_cycles"), wall_s=info.get("wall_s"), kill=info.get("kill"),
        mesh_dropped={k: v.get("dropped", 0) for k, v in mesh.items()},
        mesh_absent={k: absence_summary(v) for k, v in mesh.items()},     # issue 11 item 3
        faults=faults,
        failsafe_events=[e for e in run.events if e.get("kind") in FAILSAFE_EVENT_KINDS],
        failsafes=fsc, warnings=_warnings(info, T, mesh, fsc, faults, status))


def _warnings(info: dict, n: int, mesh: dict, failsafes: dict, faults: dict, status: str | None) -> list[str]:
    """The summary's ``warnings`` (issue 13 item 2): late realtime cycles, realtime catch-ups after a
    stalled process, and failsafes (with what explains them: injected faults or nothing)."""
    out = []
    late = info.get("late_cycles")
    if late:
        out.append(f"{late} late cycles" + (f" of {n}" if n else "") + " (realtime: the launcher did not get every "
                   "DONE within the cycle)")
    for name in sorted(mesh):
        cu = (mesh[name] or {}).get("catch_up") or {}
        if cu.get("catch_ups"):
            out.append(f"{name} was stalled: caught up {cu['catch_ups']} time(s), {cu['cycles_skipped']} cycles "
                       "skipped")
    if failsafes:
        what = ", ".join(f"{k} x{v}" for k, v in failsafes.items())
        why = "explained by injected faults" if sum(faults.values()) else "with no fault injected"
        out.append(f"failsafes fired ({what}), {why}" + (f": status {status}" if status else ""))
    return out


def save_run(rec_or_run, run_dir: str | Path, scn=None) -> Path:
    """Write a runner record (or a :class:`~sitl.mission.schema.Run`) as a run folder: ``mission.npz``,
    ``mission.json`` and ``summary.json`` (:func:`summarize`); returns the folder. Read it back with
    :func:`sitl.mission.schema.load_run`."""
    run = rec_or_run if isinstance(rec_or_run, Run) else run_from_record(rec_or_run)
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(d / "mission.npz", **run.arrays)
    (d / "mission.json").write_text(json.dumps({"format": RUN_FORMAT, "kind": run.kind, **run.meta}, indent=1,
                                               default=jsonable))
    summary = summarize(run, scn).as_dict()
    summary["run_dir"] = str(d)
    (d / "summary.json").write_text(json.dumps(summary, indent=1, default=jsonable))
    return d
