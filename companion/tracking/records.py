"""Typed records of label-free tracking (issue 14): what a companion sends (:class:`DetectionList`),
what the MUAV assembles per sensing instant (:class:`Scan`), and the tracker's state and events.

No truth and no object identity anywhere: a detection belongs to a sensor (a UAV); a track id is
the tracker's own counter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.records import ObstacleEstimate

TRACK_STATUSES: tuple[str, ...] = ("tentative", "confirmed", "deleted")


def _arr(x, n: int | None = None, dtype=np.float64) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(x, dtype=dtype).reshape(-1))
    if n is not None and a.size != n:
        raise ValueError(f"expected {n} values, got {a.size}")
    return a


@dataclass(frozen=True)
class DetectionList:
    """One UAV's unlabelled detections of one sensing instant (the companion -> MUAV message).

    ``[K]`` arrays: ``range_m`` (m, ``[0, max_range_m)``), ``range_rate_mps`` (m/s, d(range)/dt),
    ``range_var_m2`` / ``range_rate_var_m2ps2`` (CRLB at the detection's SNR), ``snr_db`` (per RE),
    ``possibly_aliased`` (bool, :mod:`companion.isac.detection`). The sensor's own navigation state
    at the instant (ENU m, m/s) travels with it (the fusion needs it)."""

    uav_id: int
    time_s: float
    sensor_position_enu_m: np.ndarray
    sensor_velocity_enu_mps: np.ndarray
    range_m: np.ndarray
    range_rate_mps: np.ndarray
    range_var_m2: np.ndarray
    range_rate_var_m2ps2: np.ndarray
    snr_db: np.ndarray
    possibly_aliased: np.ndarray

    def __post_init__(self) -> None:
        if not np.isfinite(self.time_s):
            raise ValueError("time_s must be finite")
        for name in ("sensor_position_enu_m", "sensor_velocity_enu_mps"):
            v = _arr(getattr(self, name), 3)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be finite")
            object.__setattr__(self, name, v)
        k = _arr(self.range_m).size
        for name in ("range_m", "range_rate_mps", "range_var_m2", "range_rate_var_m2ps2", "snr_db"):
            v = _arr(getattr(self, name), k)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be finite")
            object.__setattr__(self, name, v)
        if np.any(self.range_m < 0) or np.any(self.range_var_m2 <= 0) or np.any(self.range_rate_var_m2ps2 <= 0):
            raise ValueError("ranges must be >= 0 and variances > 0")
        object.__setattr__(self, "possibly_aliased", _arr(self.possibly_aliased, k, bool))

    def __len__(self) -> int:
        return int(self.range_m.size)

    @classmethod
    def from_batch(cls, batch, row: int, uav_id: int, time_s: float, position_enu_m, velocity_enu_mps) -> "DetectionList":
        """Row ``row`` of a :class:`companion.isac.detection.DetectionBatch`."""
        m = np.asarray(batch.sensor_index) == row
        return cls(int(uav_id), float(time_s), position_enu_m, velocity_enu_mps, batch.range_m[m],
                   batch.range_rate_mps[m], batch.range_var_m2[m], batch.range_rate_var_m2ps2[m],
                   batch.snr_db[m], batch.possibly_aliased[m])


@dataclass(frozen=True)
class Scan:
    """All detections of the formation at one sensing instant, flattened (MUAV side).

    ``uav_ids`` ``[P]`` and the sensors' navigation states ``position_enu_m`` / ``velocity_enu_mps``
    ``[P, 3]``; per detection ``[K]``: ``sensor`` (row into the ``[P]`` arrays), measurements,
    variances, SNR, alias flag."""

    time_s: float
    uav_ids: np.ndarray
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    sensor: np.ndarray
    range_m: np.ndarray
    range_rate_mps: np.ndarray
    range_var_m2: np.ndarray
    range_rate_var_m2ps2: np.ndarray
    snr_db: np.ndarray
    possibly_aliased: np.ndarray

    def __len__(self) -> int:
        return int(self.range_m.size)

    @property
    def n_sensors(self) -> int:
        return int(self.uav_ids.size)

    @classmethod
    def from_lists(cls, lists: Sequence[DetectionList], time_s: float | None = None) -> "Scan":
        """Lists in any order -> one scan, sensors in UAV-id order."""
        ls = sorted(lists, key=lambda d: d.uav_id)
        if len({d.uav_id for d in ls}) != len(ls):
            raise ValueError("one DetectionList per UAV")
        t = float(time_s if time_s is not None else (ls[0].time_s if ls else 0.0))

        def cat(name: str, dt=np.float64) -> np.ndarray:
            return np.concatenate([getattr(d, name) for d in ls]).astype(dt) if ls else np.zeros(0, dt)

        return cls(t, np.array([d.uav_id for d in ls], dtype=np.int64),
                   np.array([d.sensor_position_enu_m for d in ls]).reshape(-1, 3),
                   np.array([d.sensor_velocity_enu_mps for d in ls]).reshape(-1, 3),
                   np.concatenate([np.full(len(d), i, np.int64) for i, d in enumerate(ls)]) if ls else np.zeros(0, np.int64),
                   cat("range_m"), cat("range_rate_mps"), cat("range_var_m2"), cat("range_rate_var_m2ps2"),
                   cat("snr_db"), cat("possibly_aliased", bool))

    def subset(self, keep: np.ndarray) -> "Scan":
        """The scan with only the detections where ``keep`` ``[K] bool`` is true (sensors unchanged)."""
        k = np.asarray(keep, dtype=bool)
        return Scan(self.time_s, self.uav_ids, self.position_enu_m, self.velocity_enu_mps, self.sensor[k],
                    self.range_m[k], self.range_rate_mps[k], self.range_var_m2[k],
                    self.range_rate_var_m2ps2[k], self.snr_db[k], self.possibly_aliased[k])


@dataclass(frozen=True)
class TrackState:
    """One label-free track. ``track_id``: the tracker's counter (never a world index).
    ``status``: ``tentative`` / ``confirmed`` / ``deleted``. ``estimate``: the last fix or its eq. (17)
    prediction. ``mirror_state`` ``[6]``: the other hypothesis of an ``ambiguous`` fix, predicted along
    (None once resolved). ``history``: hit (True) / miss of the last updates, newest last;
    ``misses``: consecutive misses; ``hits``: total fixes."""

    track_id: int
    status: str
    estimate: ObstacleEstimate
    last_fix_s: float
    born_s: float
    history: tuple[bool, ...] = ()
    misses: int = 0
    hits: int = 1
    mirror_state: np.ndarray | None = None
    n_detections: int = 0                 #: detections of the last fix

    def __post_init__(self) -> None:
        if self.status not in TRACK_STATUSES:
            raise ValueError(f"status must be one of {TRACK_STATUSES}, got {self.status!r}")


@dataclass(frozen=True)
class TrackerEvent:
    """``track-tentative`` / ``track-confirmed`` / ``track-deleted`` (``reason``: ``m-of-n``,
    ``misses``, ``uncertain``)."""

    kind: str
    time_s: float
    track_id: int
    reason: str = ""

    def as_dict(self, names: Sequence[str] = ()) -> dict:
        d = {"kind": self.kind, "time_s": float(self.time_s), "track": f"T{self.track_id}"}
        if self.reason:
            d["reason"] = self.reason
        return d


@dataclass(frozen=True)
class Candidate:
    """A candidate object of one scan: the detections (indices into the scan) and their fix."""

    detections: tuple[int, ...]
    estimate: ObstacleEstimate
    cost: float                            #: whitened ML cost of the fix (chi-square, 2n-6 dof)
    track_id: int = -1                     #: the track whose prediction gated it (-1: new object)
    mirror_state: np.ndarray | None = field(default=None)
    #: its ranges unfolded by n x the unambiguous range fit as well (a range alias of a farther
    #: object, :func:`companion.tracking.associate.range_ambiguous`): no confirmation on it
    range_ambiguous: bool = False
