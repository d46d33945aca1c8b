"""Record of a multi-process mission run (``skyweave mission run``): merge, summary, plots, loader.

The schema (every field, both producers), the loader and the summary are the one
:mod:`sitl.mission.schema` / :mod:`sitl.mission.summary`; this module merges the parts into it.

Format (``<run>/mission.npz`` + ``<run>/mission.json``); arrays over cycles ``T``, UAVs ``P``
(scenario order, ``uav_ids``) and obstacles ``O`` (scenario order, ``obstacle_names``);
NaN where a UAV was absent (lost) or an obstacle inactive / untracked:

=========================  ===============  ===================================================
``time_s``                 [T]              cycle times, s
``uav_pos_enu_m``          [T, P, 3]        UAV positions the world saw (autopilot truth), ENU m
``uav_vel_enu_mps``        [T, P, 3]        UAV velocities, ENU m/s
``vft_enu_m``              [T, P, 3]        the MUAV's VFT of each UAV at ``time_s``
``following_error_m``      [T, P]           ``|VFT - position|`` (MUAV), m
``present``                [T, P] bool      in the MUAV's formation this cycle
``obstacle_pos_enu_m``     [T, O, 3]        obstacle truth (world)
``obstacle_est_enu_m``     [T, O, 3]        the MUAV's track (fix or eq. 17 prediction)
``obstacle_eps_p_m``       [T, O]           eq. (56) of the track's covariance, m
``obstacle_error_m``       [T, O]           ``|estimate - truth|``, m
``obstacle_dist_m``        [T, O, P]        UAV-obstacle distance at the cycle (world), m
``vft_ahead_enu_m``        [T, P, 3]        VFTS AHEAD the MUAV sent (the follower's look-ahead target)
``vft_plan_enu_m``         [T, P, 3]        VFTS PLAN the MUAV sent (for ``t + sensing period``; NaN
                                            on cycles without sensing)
``vfeo_triggered``         [T] bool         the PLAN of this cycle is VFEO's (not the nominal VFTs)
``track_state_enu``        [T, O, 6]        OBSTACLES: each track's state (ENU m, m/s) as sent
``track_cov``              [T, O, 6, 6]     its covariance (m^2, m^2/s, m^2/s^2) as sent
``track_last_fix_s``       [T, O]           its last fix time, s
``v_cmd_enu_mps``          [T, P, 3]        each companion's velocity command (after N-HSF)
``accel_cmd_enu_mps2``     [T, P, 3]        its acceleration command (eq. 7-9 input)
``roll_sp_rad`` ...        [T, P]           SET_ATTITUDE_TARGET roll / pitch / thrust sent
``avoid_active``           [T, P] bool      avoidance active
=========================  ===============  ===================================================

``mission.json``: ``info`` (launcher: clock, wall times, real-time factor, presence events),
``events`` (all processes, time-sorted: vfeo, avoid-start/end, track-new/lost, reallocate,
collision; issue 8 failsafes: autopilot-link-lost/-restored, autopilot-mode, guided-lost/-restored,
mode-request, muav-lost/-restored, vft-hold-expired, reports-lost/-restored, uav-dropped),
``mesh`` (per-process received / dropped payload counters), ``faults`` (issue 8: every injected
link fault, time-sorted, as ``companion.faults.FaultEvent.as_dict()``; :func:`load_faults`),
``autopilots`` (per UAV: the SITL autopilot's mode changes and counters, when it wrote them).

``following_error_m`` is ``|VFT - truth|`` (the world's positions); ``following_error_muav_m`` is
the MUAV's own view (its received or, with lost STATEs, propagated positions).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from companion.faults import FaultEvent, FaultKind
from companion.recorder import COMPLETE, MISSING, DiskFull, atomic_savez, atomic_write_text, load_part
from sitl.mission.authority_record import authority_timeline, plot_authority
from sitl.mission.labelfree_record import merge_labelfree
from sitl.mission.schema import Run, load_run  # noqa: F401  (the one loader)
from sitl.mission.summary import FAILSAFE_EVENT_KINDS, FOLLOWING_THRESHOLD_M, fault_counts  # noqa: F401
from sitl.mission.summary import summarize as summarize_run

COMPANION_FIELDS = ("v_cmd_enu_mps", "accel_cmd_enu_mps2", "roll_sp_rad", "pitch_sp_rad", "thrust_sp", "avoid_active")


#: a mesh run is a :class:`sitl.mission.schema.Run` (``kind="mesh"``); :func:`load_run` is the one loader
MissionRun = Run


def load_faults(run_dir: str | Path) -> list:
    """Every injected link fault of a run (:class:`companion.faults.FaultEvent`, time-sorted)."""

    meta = json.loads((Path(run_dir) / "mission.json").read_text())
    return [FaultEvent(float(e["time_s"]), str(e["link"]), FaultKind(e["kind"]), int(e["seq"]), str(e.get("detail", "")))
            for e in meta.get("faults", [])]




def _json(p: Path) -> dict:
    try:
        return json.loads(p.read_text()) if p.exists() else {}
    except (OSError, json.JSONDecodeError):
        return {}


def part_names(scn) -> list[str]:
    """The process records a run of ``scn`` has: ``world``, ``muav``, ``uav<id>`` per UAV."""
    return ["world", "muav"] + [f"uav{u}" for u in scn.uav_ids]


def _rows_at(time_s: np.ndarray, part_time_s: np.ndarray, tol_s: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``(row, keep)``: the row of ``time_s`` ``[T]`` (s) that each row of a part (times
    ``part_time_s`` ``[N]``) belongs to, and whether it has one (within ``tol_s``)."""
    t, pt = np.asarray(time_s, dtype=np.float64), np.asarray(part_time_s, dtype=np.float64)
    if not len(t) or not len(pt):
        return np.zeros(len(pt), dtype=int), np.zeros(len(pt), dtype=bool)
    i = np.clip(np.searchsorted(t, pt - tol_s), 0, len(t) - 1)
    return i, np.abs(t[i] - pt) <= tol_s


def merge(run_dir: Path, scn, info: dict) -> MissionRun:
    """Merge the process records of a run folder (complete, or the chunks a killed process left:
    :func:`companion.recorder.load_part`) into ``mission.npz`` / ``mission.json`` (atomic).
    ``meta["parts"]``: ``{name: complete | partial | missing}``; ``meta["part_rows"]``: rows each had."""
    d = Path(run_dir)
    loaded = {name: load_part(d, name) for name in part_names(scn)}
    world, muav = loaded["world"].arrays, loaded["muav"].arrays
    T = len(world.get("time_s", []))
    P, O = len(scn.uav_ids), len(scn.obstacles)
    a: dict[str, np.ndarray] = {"time_s": np.asarray(world.get("time_s", np.zeros(0)), dtype=np.float64),
                                "uav_ids": np.asarray(scn.uav_ids),
                                "obstacle_names": np.asarray([o.name for o in scn.obstacles])}
    for k in ("uav_pos_enu_m", "uav_vel_enu_mps", "obstacle_pos_enu_m", "obstacle_dist_m"):
        a[k] = world.get(k, np.zeros((0,)))
    for k in ("uav_airspeed_mps", "uav_yaw_rad"):     # issue 15: air-mass leader missions only
        if k in world:
            a[k] = world[k]
    # the MUAV keeps no row for a cycle in which no STATE reached it (a delayed or lost link):
    # its rows are placed by their time, not by their index
    rows, keep = _rows_at(a["time_s"], muav.get("time_s", np.zeros(0)))
    for k, shape in (("vft_enu_m", (P, 3)), ("following_error_m", (P,)), ("obstacle_est_enu_m", (O, 3)),
                     ("obstacle_eps_p_m", (O,)), ("vft_ahead_enu_m", (P, 3)), ("vft_plan_enu_m", (P, 3)),
                     ("track_state_enu", (O, 6)), ("track_cov", (O, 6, 6)), ("track_last_fix_s", (O,))):
        x = np.full((T,) + shape, np.nan)
        if keep.any() and k in muav:
            x[rows[keep]] = muav[k][keep]
        a[k] = x
    vt = np.zeros(T, dtype=bool)
    if keep.any() and "vfeo_triggered" in muav:
        vt[rows[keep]] = muav["vfeo_triggered"][keep]
    a["vfeo_triggered"] = vt
    pres = np.zeros((T, P), dtype=bool)
    if keep.any():
        pres[rows[keep]] = muav["present"][keep]
    a["present"] = pres
    merge_labelfree(a, muav, rows, keep, T, O)      # issue 14: label-free tracks credited (truth side)
    a["obstacle_error_m"] = np.linalg.norm(a["obstacle_est_enu_m"] - a["obstacle_pos_enu_m"], axis=2) if T else \
        np.zeros((0, O))
    a["following_error_muav_m"] = a["following_error_m"]
    if T and a["uav_pos_enu_m"].shape == a["vft_enu_m"].shape:     # issue 8: against the truth
        a["following_error_m"] = np.linalg.norm(a["vft_enu_m"] - a["uav_pos_enu_m"], axis=2)
    events, mesh, faults, autopilots = [], {}, [], {}
    for name in ("world", "muav"):
        j = loaded[name].meta
        events += j.get("events", [])
        mesh[name] = j.get("mesh", {})
        faults += j.get("faults", [])
    for f in COMPANION_FIELDS:
        sample = None
        for u in scn.uav_ids:
            c = loaded[f"uav{u}"].arrays
            if f in c and len(c[f]):
                sample = c[f]
                break
        shape = () if sample is None else sample.shape[1:]
        dtype = bool if f == "avoid_active" else np.float64
        a[f] = np.full((T, P) + shape, False if dtype is bool else np.nan, dtype=dtype)
    for i, u in enumerate(scn.uav_ids):
        c = loaded[f"uav{u}"].arrays
        j = loaded[f"uav{u}"].meta
        events += j.get("events", [])
        mesh[f"uav{u}"] = j.get("mesh", {})
        faults += j.get("faults", [])
        s = _json(d / "logs" / f"sitl{u}.json")
        if s:
            autopilots[str(u)] = {"mode_changes": s.get("mode_changes", []), "counters": s.get("counters", {})}
        if not c:
            continue
        # placed by time like the MUAV's (a realtime companion that caught up after a stall skipped
        # cycles: companion.mesh.proc.REALTIME_CATCH_UP_CYCLES); identical to by-index otherwise
        crow, ckeep = _rows_at(a["time_s"], c["time_s"])
        for f in COMPANION_FIELDS:
            if ckeep.any():
                a[f][crow[ckeep], i] = c[f][ckeep]
    events.sort(key=lambda e: (e.get("time_s", 0.0), e.get("kind", "")))
    faults.sort(key=lambda e: (e["time_s"], e["link"], e["seq"], e["kind"]))
    parts = {name: p.state for name, p in loaded.items()}
    meta = {"info": info, "events": events, "mesh": mesh, "scenario": scn.name, "seed": scn.seed,
            "faults": faults, "autopilots": autopilots, "parts": parts,
            "part_rows": {name: p.rows for name, p in loaded.items()}}
    try:
        atomic_savez(d / "mission.npz", a, compressed=True)
        atomic_write_text(d / "mission.json", json.dumps(meta, indent=1, default=_jsonable))
    except DiskFull as exc:     # row 6: the summary (small) still gets its chance; the status says why
        meta["write_error"] = str(exc)
    return MissionRun(a, meta)


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


#: keys a mesh run's summary.json has beyond the one summarize's (sitl.mission.summary.MissionSummary)
MESH_ONLY_SUMMARY_KEYS = frozenset({"parts", "part_rows", "partial", "missing_parts", "stop", "failed_child",
                                    "authority"})


def summarize(run: MissionRun, scn) -> dict:
    """``summary.json`` of a mesh run: the one :func:`sitl.mission.summary.summarize`, as a dict, plus
    the mesh-only keys: which process records exist (issue 11.4: metrics from incomplete parts are
    marked ``partial``), how the stop went, and each UAV's authority timeline (issue 12)."""
    out = summarize_run(run, scn).as_dict()
    d, info = run.meta, run.meta["info"]
    t = run.arrays["time_s"]
    parts = d.get("parts", {})
    out.update({
        "parts": parts, "part_rows": d.get("part_rows", {}),
        "partial": any(v != COMPLETE for v in parts.values()),
        "missing_parts": sorted(k for k, v in parts.items() if v == MISSING),
        "stop": info.get("stop"), "failed_child": info.get("failed_child"),
        "authority": authority_timeline(d["events"], scn.uav_ids, float(t[-1]) if len(t) else None),
    })
    return out


def make_plots(run: MissionRun, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    a = run.arrays
    t = a["time_s"]
    files = []
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    for i, u in enumerate(a["uav_ids"]):
        p = a["uav_pos_enu_m"][:, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8, label=f"u{u}")
    for j, nm in enumerate(a["obstacle_names"]):
        p = a["obstacle_pos_enu_m"][:, j]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "k--", lw=1.2)
    ax.set_xlabel("E m"), ax.set_ylabel("N m"), ax.set_zlabel("U m")
    ax.legend(fontsize=7)
    files.append(out / "trajectories_3d.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    for name, key, ylab in (("following_error", "following_error_m", "following error m"),):
        fig, ax = plt.subplots(figsize=(9, 4))
        for i, u in enumerate(a["uav_ids"]):
            ax.plot(t, a[key][:, i], lw=0.8, label=f"u{u}")
        ax.set_xlabel("t s"), ax.set_ylabel(ylab), ax.set_yscale("log"), ax.grid(alpha=0.3), ax.legend(fontsize=7)
        files.append(out / f"{name}.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 4))
    for j, nm in enumerate(a["obstacle_names"]):
        ax.plot(t, a["obstacle_error_m"][:, j], lw=1, label=f"{nm} error")
        ax.plot(t, a["obstacle_eps_p_m"][:, j], "--", lw=1, label=f"{nm} eps_P")
    ax.set_xlabel("t s"), ax.set_ylabel("m"), ax.set_yscale("log"), ax.grid(alpha=0.3), ax.legend(fontsize=7)
    files.append(out / "obstacle_error.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 4))
    for j, nm in enumerate(a["obstacle_names"]):
        ax.plot(t, np.nanmin(a["obstacle_dist_m"][:, j, :], axis=1) if len(t) else [], lw=1, label=f"nearest UAV to {nm}")
    pos = a["uav_pos_enu_m"]
    if pos.shape[1] > 1 if pos.ndim == 3 else False:
        dd = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=3)
        iu = np.triu_indices(pos.shape[1], 1)
        ax.plot(t, np.nanmin(dd[:, iu[0], iu[1]], axis=1), lw=1, label="closest UAV pair")
    ax.set_xlabel("t s"), ax.set_ylabel("distance m"), ax.set_yscale("log"), ax.grid(alpha=0.3), ax.legend(fontsize=7)
    files.append(out / "distances.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    end = float(t[-1]) if len(t) else 0.0
    files.append(plot_authority(authority_timeline(run.events, list(a["uav_ids"]), end), out, end))
    return files


def write_run(run_dir: Path, scn, info: dict, *, plots: bool = True) -> dict:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        run = merge(run_dir, scn, info)
        summary = summarize(run, scn)
        if run.meta.get("write_error"):
            summary["status"] = f"failed: {run.meta['write_error']}"
            summary["write_error"] = run.meta["write_error"]
            plots = False
        if plots and len(run.arrays["time_s"]):
            try:
                make_plots(run, Path(run_dir) / "plots")
            except Exception as exc:            # plots never fail a mission
                summary["plot_error"] = str(exc)
    atomic_write_text(Path(run_dir) / "summary.json", json.dumps(summary, indent=1, default=_jsonable))
    return summary
