"""The mission record: truth, estimates, VFTs, commands and events, saved as ``.npz`` + ``.json``.

Time axis: states are sampled at ``t_k = k dt`` for ``k = 0..T`` (``[T+1, ...]``); the
commands of cycle ``k`` act on ``[t_k, t_{k+1})`` (``[T, ...]``). Shapes: ``P`` UAVs
(scenario order), ``O`` obstacles (scenario order). Missing values are NaN (no
track, inactive obstacle). All ENU, m, m/s, m/s^2, rad, N.

Array fields (``MissionRecord.arrays``)
  time_s [T+1]; uav_pos_enu_m, uav_vel_enu_mps [T+1,P,3]; leader_pos_enu_m, leader_vel_enu_mps [T+1,3];
  vft_nominal_enu_m (uniform VFTs at t_k), vft_assigned_enu_m (what the MUAV assigned for t_k) [T+1,P,3];
  obstacle_pos_enu_m [T+1,O,3] (truth; NaN when absent); obstacle_active [T+1,O];
  est_pos_enu_m, est_vel_enu_mps [T+1,O,3] (the track at t_k, fresh fix or prediction);
  est_fresh [T+1,O] (a fix at t_k); est_sigma_p_m [T+1,O] (sqrt tr P_pos of the track);
  n_reports [T+1,O]; predicted_eps_p_m, vfeo_eps_p_m [T+1]; vfeo_triggered [T+1];
  v_path_enu_mps, v_sense_enu_mps, v_cmd_enu_mps, accel_cmd_enu_mps2 [T,P,3];
  avoid_active, saturated [T,P]; predicted_min_distance_m [T,P]; bank_rad, load_factor, thrust_n [T,P].

This is the runner's working layout; the one schema of a run (both producers, one loader, one
summarize) is :mod:`sitl.mission.schema` (:func:`~sitl.mission.schema.run_from_record` converts,
:func:`sitl.mission.summary.save_run` writes a run folder).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.events import Event
from companion.pipeline.plan import nominal_targets

FORMAT = "skyweave-mission-record-v1"


@dataclass(frozen=True)
class MissionRecord:
    """A flown mission (module docstring). ``meta`` is JSON-serialisable; ``events`` a list of dicts."""

    arrays: dict
    meta: dict
    events: tuple = ()

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def wall_s(self) -> float:
        return float(self.meta.get("wall_s", float("nan")))

    def save(self, path_prefix: str | Path) -> tuple[Path, Path]:
        """Write ``<prefix>.npz`` and ``<prefix>.json``; returns both paths."""
        p = Path(path_prefix)
        p.parent.mkdir(parents=True, exist_ok=True)
        npz = p.with_suffix(".npz")
        js = p.with_suffix(".json")
        np.savez_compressed(npz, **self.arrays)
        js.write_text(json.dumps({"format": FORMAT, "meta": self.meta, "events": list(self.events)}, indent=1,
                                 default=_json_default))
        return npz, js


def load_record(path_prefix: str | Path) -> MissionRecord:
    """Load a record written by :meth:`MissionRecord.save` (``ValueError`` if missing / wrong format)."""
    p = Path(path_prefix)
    if p.is_dir():
        raise ValueError(f"mission record {p}: a run folder; read it with sitl.mission.schema.load_run "
                         "(and schema.record_from_run for the MissionRecord)")
    npz, js = p.with_suffix(".npz"), p.with_suffix(".json")
    if not npz.is_file() or not js.is_file():
        raise ValueError(f"mission record {p}: need both {npz.name} and {js.name}")
    doc = json.loads(js.read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"mission record {js}: format {doc.get('format')!r}, expected {FORMAT!r}")
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    return MissionRecord(arrays=arrays, meta=doc["meta"], events=tuple(doc["events"]))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


@dataclass
class RecordBuilder:
    """Collects one mission cycle by cycle (used by :func:`sitl.mission.runner.run_mission`)."""

    scn: object
    leader_path: object
    follower_name: str = ""
    events: list = field(default_factory=list)

    def __post_init__(self) -> None:
        s = self.scn
        T, P, O = s.n_steps, len(s.uavs), len(s.obstacles)
        nan = np.nan
        self.a = {
            "time_s": np.arange(T + 1) * s.dt_s,
            "uav_pos_enu_m": np.full((T + 1, P, 3), nan), "uav_vel_enu_mps": np.full((T + 1, P, 3), nan),
            "leader_pos_enu_m": np.full((T + 1, 3), nan), "leader_vel_enu_mps": np.full((T + 1, 3), nan),
            "vft_nominal_enu_m": np.full((T + 1, P, 3), nan), "vft_assigned_enu_m": np.full((T + 1, P, 3), nan),
            "obstacle_pos_enu_m": np.full((T + 1, O, 3), nan), "obstacle_active": np.zeros((T + 1, O), bool),
            "est_pos_enu_m": np.full((T + 1, O, 3), nan), "est_vel_enu_mps": np.full((T + 1, O, 3), nan),
            "est_fresh": np.zeros((T + 1, O), bool), "est_sigma_p_m": np.full((T + 1, O), nan),
            "est_cov_pos_m2": np.full((T + 1, O, 3, 3), nan),
            "n_reports": np.zeros((T + 1, O), np.int64),
            "predicted_eps_p_m": np.full(T + 1, nan), "vfeo_eps_p_m": np.full(T + 1, nan),
            "vfeo_triggered": np.zeros(T + 1, bool),
            "v_path_enu_mps": np.full((T, P, 3), nan), "v_sense_enu_mps": np.full((T, P, 3), nan),
            "v_cmd_enu_mps": np.full((T, P, 3), nan), "accel_cmd_enu_mps2": np.full((T, P, 3), nan),
            "avoid_active": np.zeros((T, P), bool), "saturated": np.zeros((T, P), bool),
            "predicted_min_distance_m": np.full((T, P), nan),
            "bank_rad": np.full((T, P), nan), "load_factor": np.full((T, P), nan), "thrust_n": np.full((T, P), nan),
        }

    def event(self, kind: str, time_s: float, **data) -> None:
        """A keyword-form event (the track stage's ``TrackEvent.as_dict``); prefer :meth:`add`."""
        self.events.append({"kind": kind, "time_s": float(time_s), **data})

    def add(self, event: Event) -> None:
        """A typed :class:`companion.events.Event`, stored as its ``as_dict()``."""
        self.events.append(event.as_dict())

    def _state(self, k: int, t: float, state, truths, tracks) -> None:

        a = self.a
        a["uav_pos_enu_m"][k] = state.position_enu_m
        a["uav_vel_enu_mps"][k] = state.velocity_enu_mps
        a["leader_pos_enu_m"][k] = self.leader_path.position(t)
        a["leader_vel_enu_mps"][k] = self.leader_path.velocity(t)
        a["vft_nominal_enu_m"][k] = nominal_targets(self.scn, self.leader_path, t).targets_enu_m
        a["vft_assigned_enu_m"][k] = state.targets.targets_enu_m
        for i, o in enumerate(self.scn.obstacles):
            if o.active(t):
                a["obstacle_pos_enu_m"][k, i] = o.position_at(t)
                a["obstacle_active"][k, i] = True
        for tr in tracks:
            a["est_pos_enu_m"][k, tr.index] = tr.estimate.position_enu_m
            a["est_vel_enu_mps"][k, tr.index] = tr.estimate.velocity_enu_mps
            a["est_sigma_p_m"][k, tr.index] = float(np.sqrt(max(np.trace(tr.estimate.covariance[:3, :3]), 0.0)))
            a["est_cov_pos_m2"][k, tr.index] = tr.estimate.covariance[:3, :3]
            a["est_fresh"][k, tr.index] = abs(tr.last_fix_s - t) < 1e-9

    def air_data(self, k: int, air) -> None:
        """Issue 15, air-mass leader only: cycle ``k``'s air data the leader was advanced with
        (``air``: per UAV ``(v_ground [3], airspeed m/s, NED heading rad)``; the replay's input)."""
        a, T, P = self.a, self.scn.n_steps, len(self.scn.uavs)
        if "uav_airspeed_mps" not in a:
            a["uav_airspeed_mps"], a["uav_yaw_rad"] = np.full((T + 1, P), np.nan), np.full((T + 1, P), np.nan)
        a["uav_airspeed_mps"][k] = [x[1] for x in air]
        a["uav_yaw_rad"][k] = [x[2] for x in air]

    def cycle(self, k, t, state, truths, sensing, tracks, plan, g, dyn) -> None:
        a = self.a
        self._state(k, t, state, truths, tracks)
        for i, sr in sensing.items():
            a["n_reports"][k, i] = len(sr.reports)
        if plan is not None:
            a["predicted_eps_p_m"][k] = plan.predicted_eps_p_m
            a["vfeo_eps_p_m"][k] = plan.vfeo_eps_p_m
            a["vfeo_triggered"][k] = plan.vfeo_triggered
        a["v_path_enu_mps"][k] = g.v_path_enu_mps
        a["v_sense_enu_mps"][k] = g.v_sense_enu_mps
        a["v_cmd_enu_mps"][k] = g.v_cmd_enu_mps
        a["avoid_active"][k] = g.avoid_active
        a["predicted_min_distance_m"][k] = g.predicted_min_distance_m
        a["accel_cmd_enu_mps2"][k] = dyn.accel_cmd_enu_mps2
        a["bank_rad"][k] = dyn.bank_rad
        a["load_factor"][k] = dyn.load_factor
        a["thrust_n"][k] = dyn.thrust_n
        a["saturated"][k] = dyn.saturated

    def final(self, k, t, state, truths, tracks) -> None:
        self._state(k, t, state, truths, tracks)

    def build(self, wall_s: float) -> MissionRecord:
        s = self.scn
        meta = {"scenario": s.name, "seed": s.seed, "dt_s": s.dt_s, "duration_s": s.duration_s,
                "uav_ids": list(s.uav_ids), "muav_id": s.muav_id,
                "half_span_m": [u.half_span_m for u in s.uavs],
                "obstacles": [{"name": o.name, "radius_m": o.radius_m, "appear_s": o.appear_s,
                               "disappear_s": o.disappear_s if np.isfinite(o.disappear_s) else None,
                               "velocity_enu_mps": list(o.velocity_enu_mps)} for o in s.obstacles],
                "radius_m": s.radius_m, "r_min_m": s.r_min_m, "r_s_m": s.r_s_m, "zeta_m": s.zeta_m,
                "snr_model": s.sensing.snr_model, "snr_db": s.sensing.snr_db, "estimator": s.sensing.estimator,
                "vfeo": {"enabled": s.vfeo.enabled, "method": s.vfeo.method, "mode": s.vfeo.mode},
                "avoidance": {"trigger": s.avoidance.trigger, "projection": s.avoidance.projection,
                              "obstacle_feedforward": s.avoidance.obstacle_feedforward,
                              "gain_per_s": s.avoidance.gain_per_s, "margin_sigma": s.avoidance.margin_sigma},
                "dynamics": s.follower.dynamics, "follower": self.follower_name, "wall_s": float(wall_s)}
        return MissionRecord(arrays=self.a, meta=meta, events=tuple(self.events))
