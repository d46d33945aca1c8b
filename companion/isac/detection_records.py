"""Records of label-free detection (issue 14, item 2): one :class:`Detection` and the
batched :class:`DetectionBatch` of :func:`companion.isac.detection.detect`. No truth, no
object identity; ``sensor_index`` is the batch row (which UAV saw it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.isac.estimators import RangeDopplerEstimate


@dataclass(frozen=True)
class Detection:
    """One unlabelled detection of one sensor. ``sensor_index`` is the row of the batch
    (which UAV saw it), never an object identity. Range in ``[0, max_range_m)`` (m),
    range rate d(range)/dt (m/s, positive receding), per-RE SNR (dB), CRLB variances,
    alias flags (module docstring); ``alt_range_rate_mps`` is NaN without a rate alias."""

    sensor_index: int
    range_m: float
    range_rate_mps: float
    snr_db: float
    range_var_m2: float
    range_rate_var_m2ps2: float
    rate_alias: bool
    range_alias: bool
    alt_range_rate_mps: float

    @property
    def possibly_aliased(self) -> bool:
        return self.rate_alias or self.range_alias

    def to_estimate(self) -> RangeDopplerEstimate:
        """The single-target record (method "refined"), e.g. for
        :func:`companion.isac.estimators.to_report` with the sensor's own state.
        The alias flags do not travel: check them before."""
        return RangeDopplerEstimate(self.range_m, self.range_rate_mps, self.snr_db,
                                    self.range_var_m2, self.range_rate_var_m2ps2, "refined")


@dataclass(frozen=True)
class DetectionBatch:
    """All detections of a batch of sensors, ``[K]`` arrays (fields of :class:`Detection`),
    sorted by sensor then by decreasing SNR; ``n_sensors`` the batch size P; ``passes``
    the cancellation passes run."""

    sensor_index: np.ndarray
    range_m: np.ndarray
    range_rate_mps: np.ndarray
    snr_db: np.ndarray
    range_var_m2: np.ndarray
    range_rate_var_m2ps2: np.ndarray
    rate_alias: np.ndarray
    range_alias: np.ndarray
    alt_range_rate_mps: np.ndarray
    n_sensors: int
    passes: int

    def __len__(self) -> int:
        return int(self.range_m.shape[0])

    @property
    def possibly_aliased(self) -> np.ndarray:
        return self.rate_alias | self.range_alias

    def __getitem__(self, i: int) -> Detection:
        return Detection(int(self.sensor_index[i]), float(self.range_m[i]),
                         float(self.range_rate_mps[i]), float(self.snr_db[i]),
                         float(self.range_var_m2[i]), float(self.range_rate_var_m2ps2[i]),
                         bool(self.rate_alias[i]), bool(self.range_alias[i]),
                         float(self.alt_range_rate_mps[i]))

    def records(self) -> tuple[Detection, ...]:
        return tuple(self[i] for i in range(len(self)))

    def for_sensor(self, p: int) -> tuple[Detection, ...]:
        """The detections of sensor ``p`` (batch row)."""
        return tuple(self[i] for i in np.nonzero(self.sensor_index == p)[0])
