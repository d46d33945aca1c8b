"""Per-resource-element SNR models for the DM-RS radar echo.

SNR here is always the per-resource-element SNR ``|b|^2 / sigma^2`` of eq. (31)
(signal and noise per DM-RS resource element after the division by the known
transmit symbol), in dB. Two models:

- :class:`FixedSnr`: the paper's setting, the same SNR at every range (Table 1: 20 dB).
- :class:`RadarEquationSnr`: monostatic radar equation, ``SNR ~ r^-4``, so that
  sensing degrades with range. The received power spread over the ``N``
  subcarriers against the noise in ``N df`` gives the same ratio per resource
  element as in total::

      SNR = Pt Gt Gr lambda^2 sigma_rcs / ((4 pi)^3 r^4 k T0 F (N df) L)

  Defaults (a small mmWave UAV radio): Pt 1 W (30 dBm), Gt = Gr = 27 dBi
  (a 16 x 16 patch array, about 8 cm square at 24 GHz), RCS 1 m^2 (a small
  obstacle or another UAV), noise figure 7 dB, system losses 3 dB, T0 290 K.
  With Table 1 (24 GHz, N df = 30.72 MHz) that is 102.1 dB at 1 m, i.e. about
  34 dB at 50 m, 22 dB at 100 m, 3 dB at 300 m and -9 dB at 600 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from companion.constants import (
    BOLTZMANN_J_PER_K,
    NOISE_TEMPERATURE_K,
    SPEED_OF_LIGHT_MPS,
)

#: Range of SNR values (dB) the chain accepts; outside it a ValueError is raised.
SNR_DB_LIMITS: tuple[float, float] = (-60.0, 150.0)


def check_snr_db(snr_db, name: str = "snr_db") -> np.ndarray:
    """Validate SNR values in dB (finite, inside :data:`SNR_DB_LIMITS`); return float64 array."""
    s = np.asarray(snr_db, dtype=np.float64)
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{name} must be finite, got {snr_db!r}")
    lo, hi = SNR_DB_LIMITS
    if np.any(s < lo) or np.any(s > hi):
        raise ValueError(f"{name} must be within [{lo}, {hi}] dB, got min {s.min()}, max {s.max()}")
    return s


@runtime_checkable
class SnrModel(Protocol):
    """Anything that maps range ``[...] m`` to per-RE SNR ``[...] dB``."""

    def snr_db(self, range_m) -> np.ndarray: ...


@dataclass(frozen=True)
class FixedSnr:
    """The paper's model: the same per-RE SNR at every range (Table 1: 20 dB)."""

    value_db: float = 20.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "value_db", float(check_snr_db(self.value_db, "value_db")))

    def snr_db(self, range_m) -> np.ndarray:
        """``[...] float64`` dB, the shape of ``range_m``."""
        r = np.asarray(range_m, dtype=np.float64)
        return np.full(r.shape, self.value_db)


def _db(x: float) -> float:
    return 10.0 * math.log10(x)


@dataclass(frozen=True)
class RadarEquationSnr:
    """Monostatic radar-equation SNR per resource element (module docstring; defaults there)."""

    carrier_frequency_hz: float = 24.0e9
    bandwidth_hz: float = 256 * 120.0e3
    tx_power_w: float = 1.0
    tx_gain_dbi: float = 27.0
    rx_gain_dbi: float = 27.0
    rcs_m2: float = 1.0
    noise_figure_db: float = 7.0
    system_loss_db: float = 3.0
    noise_temperature_k: float = NOISE_TEMPERATURE_K
    min_range_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("carrier_frequency_hz", "bandwidth_hz", "tx_power_w", "rcs_m2",
                     "noise_temperature_k", "min_range_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0.0:
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("tx_gain_dbi", "rx_gain_dbi", "noise_figure_db", "system_loss_db"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or not -50.0 <= v <= 80.0:
                raise ValueError(f"{name} must be finite and within [-50, 80] dB, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.noise_figure_db < 0.0:
            raise ValueError(f"noise_figure_db must be >= 0, got {self.noise_figure_db}")

    @classmethod
    def for_config(cls, config, **overrides) -> "RadarEquationSnr":
        """Radar-equation model with carrier and bandwidth taken from a :class:`DmrsConfig`."""
        return cls(carrier_frequency_hz=config.carrier_frequency_hz,
                   bandwidth_hz=config.bandwidth_hz, **overrides)

    @property
    def snr_at_1m_db(self) -> float:
        """SNR extrapolated to 1 m, dB (the r^-4 law's constant)."""
        lam = SPEED_OF_LIGHT_MPS / self.carrier_frequency_hz
        num = _db(self.tx_power_w) + self.tx_gain_dbi + self.rx_gain_dbi + _db(lam**2 * self.rcs_m2)
        den = (_db((4.0 * math.pi) ** 3) + _db(BOLTZMANN_J_PER_K * self.noise_temperature_k)
               + self.noise_figure_db + _db(self.bandwidth_hz) + self.system_loss_db)
        return num - den

    def snr_db(self, range_m) -> np.ndarray:
        """``[...] float64`` per-RE SNR in dB at ``range_m`` (m, >= ``min_range_m``)."""
        r = np.asarray(range_m, dtype=np.float64)
        if not np.all(np.isfinite(r)):
            raise ValueError("range_m must be finite")
        if np.any(r < self.min_range_m):
            raise ValueError(f"range_m must be >= min_range_m ({self.min_range_m} m), got min {r.min()}")
        return self.snr_at_1m_db - 40.0 * np.log10(r)


def snr_model(sensing, config):
    """The SNR model of a scenario's ``[sensing]`` table (``fixed``: Table 1; ``radar``: the radar
    equation at ``sensing.rcs_m2``) for ``config``."""
    if sensing.snr_model == "fixed":
        return FixedSnr(sensing.snr_db)
    return RadarEquationSnr.for_config(config, rcs_m2=sensing.rcs_m2)
