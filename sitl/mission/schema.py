"""The one mission-record schema and its loader (:func:`load_run`; the runner's writer: :func:`sitl.mission.summary.save_run`).

Both producers of a mission record write it: the in-process runner (:func:`sitl.mission.runner.run_mission`,
converted by :func:`run_from_record`) and the multi-process mission (:func:`sitl.mission.mesh_record.merge`
of the world, MUAV and companion parts). A run is a folder ``<run>/mission.npz`` (arrays),
``<run>/mission.json`` (meta, events) and ``<run>/summary.json`` (:func:`sitl.mission.summary.summarize`).

Time axis (one convention for both): row ``k`` of every array is the sample at ``time_s[k]``
(``T = len(time_s)`` rows). States (positions, VFTs, tracks) are those AT ``time_s[k]``; commands
of row ``k`` (``v_cmd_enu_mps`` ...) are the ones computed at ``time_s[k]`` and act on
``[time_s[k], time_s[k+1])``. The runner issues no command at its last sample: its command rows
``T-1`` are NaN (False for booleans). The runner's own :class:`sitl.mission.record.MissionRecord`
keeps its ``[T+1]`` / ``[T]`` layout; :func:`run_from_record` / :func:`record_from_run` convert.

NaN conventions: NaN where the quantity does not exist at that sample: a lost / absent UAV
(``present`` False), an inactive obstacle (truth), no track (estimate, eps_P), no command.
Booleans are False there. Frames: ENU (m, m/s, m/s^2) about the scenario origin; angles rad.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.mission.record import FORMAT as RECORD_FORMAT
from sitl.mission.record import MissionRecord, load_record

#: ``mission.json`` ``format`` of a run folder written by :func:`save_run`.
RUN_FORMAT = "skyweave-mission-run-v1"


@dataclass(frozen=True)
class Field:
    """One array of the schema. ``shape`` in terms of ``T`` (samples), ``P`` (UAVs, scenario order,
    ``uav_ids``), ``O`` (obstacles, scenario order, ``obstacle_names``)."""

    name: str
    shape: str
    units: str
    frame: str
    producer: str        #: who fills it: runner / world / muav / companion / derived (by the loader or merge)
    meaning: str
    required: bool = True


#: Every array of a run. ``required`` ones are written by both producers (same name, same quantity).
FIELDS: tuple[Field, ...] = (
    Field("time_s", "[T]", "s", "-", "runner, world", "sample times (lockstep cycle k: k dt)"),
    Field("uav_ids", "[P]", "-", "-", "runner, merge", "UAV ids, scenario order"),
    Field("obstacle_names", "[O]", "-", "-", "runner, merge", "obstacle names, scenario order"),
    Field("uav_pos_enu_m", "[T,P,3]", "m", "ENU", "runner, world", "UAV position truth (NaN: lost)"),
    Field("uav_vel_enu_mps", "[T,P,3]", "m/s", "ENU", "runner, world", "UAV velocity truth"),
    Field("present", "[T,P] bool", "-", "-", "runner (all True), muav", "UAV in the MUAV's formation"),
    Field("vft_enu_m", "[T,P,3]", "m", "ENU", "runner (assigned VFT), muav", "the VFT the MUAV assigned for the sample"),
    Field("following_error_m", "[T,P]", "m", "-", "derived", "eq. 13 |vft_enu_m - uav_pos_enu_m| (truth)"),
    Field("obstacle_pos_enu_m", "[T,O,3]", "m", "ENU", "runner, world", "obstacle truth (NaN: inactive)"),
    Field("obstacle_est_enu_m", "[T,O,3]", "m", "ENU", "runner, muav", "the track (fix or eq. 17 prediction; NaN: none)"),
    Field("obstacle_eps_p_m", "[T,O]", "m", "-", "runner, muav", "eq. 56 sqrt(tr P_pos) of the track covariance"),
    Field("obstacle_error_m", "[T,O]", "m", "-", "derived", "|obstacle_est_enu_m - obstacle_pos_enu_m|"),
    Field("obstacle_dist_m", "[T,O,P]", "m", "-", "runner (derived), world", "UAV-obstacle distance at the sample"),
    Field("v_cmd_enu_mps", "[T,P,3]", "m/s", "ENU", "runner, companion", "velocity command (after N-HSF)"),
    Field("accel_cmd_enu_mps2", "[T,P,3]", "m/s^2", "ENU", "runner, companion", "acceleration command"),
    Field("avoid_active", "[T,P] bool", "-", "-", "runner, companion", "avoidance active"),
    # mesh only
    Field("following_error_muav_m", "[T,P]", "m", "-", "muav", "the MUAV's own |VFT - position| view", False),
    Field("roll_sp_rad", "[T,P]", "rad", "body", "companion", "SET_ATTITUDE_TARGET roll sent", False),
    Field("pitch_sp_rad", "[T,P]", "rad", "body", "companion", "SET_ATTITUDE_TARGET pitch sent", False),
    Field("thrust_sp", "[T,P]", "0..1", "-", "companion", "SET_ATTITUDE_TARGET thrust sent", False),
    # mesh only, label-free sensing (issue 14; sitl.mission.labelfree_record)
    Field("lf_track_id", "[T,S]", "-", "-", "muav", "confirmed label-free track ids published (NaN: empty slot)", False),
    Field("lf_track_state_enu", "[T,S,6]", "m, m/s", "ENU", "muav", "their states as sent", False),
    Field("lf_track_cov", "[T,S,6,6]", "m^2 ...", "ENU", "muav", "their covariances as sent", False),
    Field("lf_track_last_fix_s", "[T,S]", "s", "-", "muav", "their last fix times", False),
    Field("lf_track_obstacle", "[T,S]", "-", "-", "derived", "obstacle credited (within 10 m, optimal), -1 none", False),
    Field("lf_track_friend", "[T,S]", "-", "-", "derived", "1: an uncredited track within 10 m of a UAV", False),
    # runner only
    # issue 15, [leader] speed_reference = "air" only: the air data the air-mass leader was advanced with
    Field("uav_airspeed_mps", "[T,P]", "m/s", "-", "runner, world", "STATE true airspeed (VFR_HUD)", False),
    Field("uav_yaw_rad", "[T,P]", "rad", "NED", "runner, world", "STATE heading (ATTITUDE yaw)", False),
    Field("leader_pos_enu_m", "[T,3]", "m", "ENU", "runner", "virtual leader position", False),
    Field("leader_vel_enu_mps", "[T,3]", "m/s", "ENU", "runner", "virtual leader velocity", False),
    Field("vft_nominal_enu_m", "[T,P,3]", "m", "ENU", "runner", "uniform (nominal) VFTs", False),
    Field("obstacle_active", "[T,O] bool", "-", "-", "runner", "obstacle exists at the sample", False),
    Field("obstacle_est_vel_enu_mps", "[T,O,3]", "m/s", "ENU", "runner", "track velocity", False),
    Field("est_fresh", "[T,O] bool", "-", "-", "runner", "a fix at the sample", False),
    Field("est_cov_pos_m2", "[T,O,3,3]", "m^2", "ENU", "runner", "track position covariance", False),
    Field("n_reports", "[T,O] int", "-", "-", "runner", "sensing reports of the obstacle", False),
    Field("predicted_eps_p_m", "[T]", "m", "-", "runner", "predicted eps_P(k+1) at the nominal VFTs", False),
    Field("vfeo_eps_p_m", "[T]", "m", "-", "runner", "eps_P at VFEO's optimum", False),
    Field("vfeo_triggered", "[T] bool", "-", "-", "runner", "VFEO ran", False),
    Field("v_path_enu_mps", "[T,P,3]", "m/s", "ENU", "runner", "path-following velocity", False),
    Field("v_sense_enu_mps", "[T,P,3]", "m/s", "ENU", "runner", "sensing velocity term", False),
    Field("saturated", "[T,P] bool", "-", "-", "runner", "kinetics saturated", False),
    Field("predicted_min_distance_m", "[T,P]", "m", "-", "runner", "N-HSF predicted closest approach", False),
    Field("bank_rad", "[T,P]", "rad", "-", "runner", "bank angle", False),
    Field("load_factor", "[T,P]", "-", "-", "runner", "load factor", False),
    Field("thrust_n", "[T,P]", "N", "-", "runner", "thrust", False),
)
FIELD = {f.name: f for f in FIELDS}
REQUIRED = tuple(f.name for f in FIELDS if f.required)

#: runner record name -> schema name (same quantity)
RECORD_RENAMES = {"vft_assigned_enu_m": "vft_enu_m", "est_pos_enu_m": "obstacle_est_enu_m",
                  "est_sigma_p_m": "obstacle_eps_p_m", "est_vel_enu_mps": "obstacle_est_vel_enu_mps"}
#: runner record arrays with one row per cycle ``[T-1]`` (commands), padded to ``[T]`` in a run
RECORD_COMMAND_FIELDS = ("v_path_enu_mps", "v_sense_enu_mps", "v_cmd_enu_mps", "accel_cmd_enu_mps2",
                         "avoid_active", "saturated", "predicted_min_distance_m", "bank_rad", "load_factor",
                         "thrust_n")


@dataclass(frozen=True)
class Run:
    """A mission run of either producer (``kind`` ``"runner"`` or ``"mesh"``), in the schema.
    ``meta``: ``scenario``, ``seed``, ``events`` (dicts with ``kind``, ``time_s``), ``info``, and
    producer-specific keys (``record`` for a runner: the record's meta; ``mesh``/``faults``/...)."""

    arrays: dict
    meta: dict
    kind: str = "mesh"

    def __getitem__(self, k):
        return self.arrays[k]

    @property
    def events(self) -> list[dict]:
        return self.meta.get("events", [])


def missing_fields(arrays: dict) -> list[str]:
    """The required schema fields ``arrays`` lacks (``[]``: a complete run)."""
    return [k for k in REQUIRED if k not in arrays]


def shape_problems(arrays: dict) -> list[str]:
    """Every way ``arrays`` departs from the schema: a missing required field, or a field whose leading
    dimensions are not its :class:`Field` shape in ``T = len(time_s)``, ``P = len(uav_ids)``,
    ``O = len(obstacle_names)`` (``[]``: conforms)."""
    out = [f"{k}: missing" for k in missing_fields(arrays)]
    if out:
        return out
    dims = {"T": len(arrays["time_s"]), "P": len(arrays["uav_ids"]), "O": len(arrays["obstacle_names"])}
    for k, x in arrays.items():
        f = FIELD.get(k)
        if f is None:
            continue
        want = tuple(dims.get(d, int(d) if d.isdigit() else -1) for d in f.shape.split("]")[0].strip("[").split(","))
        if tuple(np.shape(x))[:len(want)] != want or np.ndim(x) != len(want):
            out.append(f"{k}: shape {np.shape(x)}, expected {f.shape} = {want}")
    return out


def _pad(x: np.ndarray) -> np.ndarray:
    fill = False if x.dtype == bool else np.nan
    pad = np.full((1,) + x.shape[1:], fill, dtype=x.dtype if x.dtype == bool else np.float64)
    return np.concatenate([x.astype(pad.dtype), pad], axis=0)


def run_from_record(rec: MissionRecord) -> Run:
    """The schema view of a runner record (module docstring: renames, command rows padded with NaN)."""
    a = {RECORD_RENAMES.get(k, k): (_pad(v) if k in RECORD_COMMAND_FIELDS else v) for k, v in rec.arrays.items()}
    m = rec.meta
    T, P = len(a["time_s"]), len(m["uav_ids"])
    a["uav_ids"] = np.asarray(m["uav_ids"])
    a["obstacle_names"] = np.asarray([o["name"] for o in m["obstacles"]])
    a["present"] = np.all(np.isfinite(a["uav_pos_enu_m"]), axis=2) if T else np.zeros((0, P), bool)
    a["following_error_m"] = np.linalg.norm(a["vft_enu_m"] - a["uav_pos_enu_m"], axis=2)
    a["obstacle_error_m"] = np.linalg.norm(a["obstacle_est_enu_m"] - a["obstacle_pos_enu_m"], axis=2)
    a["obstacle_dist_m"] = np.linalg.norm(a["obstacle_pos_enu_m"][:, :, None, :] - a["uav_pos_enu_m"][:, None, :, :],
                                          axis=3)
    meta = {"scenario": m["scenario"], "seed": m["seed"], "events": sorted(rec.events, key=_event_key),
            "info": {"status": "ok", "clock": "in-process", "wall_s": m.get("wall_s")}, "record": m}
    return Run(a, meta, "runner")


def record_from_run(run: Run) -> MissionRecord:
    """The runner record back from its schema view (inverse of :func:`run_from_record`)."""
    if run.kind != "runner" or "record" not in run.meta:
        raise ValueError("not a runner run: only a run written by the in-process runner has a MissionRecord")
    back = {v: k for k, v in RECORD_RENAMES.items()}
    derived = {"uav_ids", "obstacle_names", "present", "following_error_m", "obstacle_error_m", "obstacle_dist_m"}
    a = {}
    for k, v in run.arrays.items():
        if k in derived:
            continue
        name = back.get(k, k)
        a[name] = v[:-1] if name in RECORD_COMMAND_FIELDS else v
    return MissionRecord(arrays=a, meta=run.meta["record"], events=tuple(run.events))


def _event_key(e: dict):
    return (e.get("time_s", 0.0), e.get("kind", ""))


def jsonable(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def load_run(path: str | Path) -> Run:
    """The one loader: a run folder of either producer (``mission.npz`` + ``mission.json``), or an
    old runner record prefix (``<prefix>.npz`` + ``<prefix>.json``, :func:`load_record`).
    ``ValueError`` naming the path if it is neither."""
    p = Path(path)
    if p.is_dir():
        npz, js = p / "mission.npz", p / "mission.json"
        if not npz.is_file() or not js.is_file():
            raise ValueError(f"mission run {p}: need mission.npz and mission.json")
        meta = json.loads(js.read_text())
        kind = meta.pop("kind", "mesh")
        meta.pop("format", None)
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return Run(arrays, meta, kind)
    if p.with_suffix(".npz").is_file() and p.with_suffix(".json").is_file():
        doc = json.loads(p.with_suffix(".json").read_text())
        if doc.get("format") == RECORD_FORMAT:
            return run_from_record(load_record(p))
    raise ValueError(f"mission run {p}: not a run folder (mission.npz + mission.json) nor a runner record prefix")


def markdown_table() -> str:
    """The schema as the markdown table of ``docs/records.md`` (kept equal by a unit test)."""
    rows = ["| field | shape | units | frame | producer | required | meaning |", "|---|---|---|---|---|---|---|"]
    rows += [f"| `{f.name}` | {f.shape} | {f.units} | {f.frame} | {f.producer} | {'yes' if f.required else 'no'} "
             f"| {f.meaning} |" for f in FIELDS]
    return "\n".join(rows)
