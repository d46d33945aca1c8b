"""2-D CA-CFAR on the 2x oversampled DM-RS range-Doppler map (issue 14, item 2).

Square-law detection in exponential noise; for the cell under test the training
cells are those of the same parity on both axes (same-parity cells of the 2x
zero-padded map sit one resolution cell apart and are nearly independent), in a
window of ``guard + train`` resolution cells per side minus the guard box. Threshold
``T = alpha / N * sum(train)``, ``alpha = N (Pfa^(-1/N) - 1)`` (REFERENCE.md, CA-CFAR),
``N`` counted per cell: the rate axis is cut at its edges, the range axis is
circular (the range spectrum is exactly periodic). Arrays ``[P, D, K]`` (sensor,
rate cell, range cell) float.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage

CFAR_KINDS: tuple[str, ...] = ("ca",)


@dataclass(frozen=True)
class CfarConfig:
    """Detector design. Window sizes in resolution cells (2 map cells) per side.

    ``pfa``: design false-alarm probability per map cell (default 1e-6: 0.02 false
    crossings per 82 x 256 map). ``max_passes`` bounds the cancellation loop,
    ``max_detections`` the list per sensor.
    """

    kind: str = "ca"
    pfa: float = 1e-6
    guard_rate_cells: int = 2
    guard_range_cells: int = 2
    train_rate_cells: int = 4
    train_range_cells: int = 8
    same_pass_window_db: float = 4.0
    max_passes: int = 8
    max_detections: int = 24
    max_sweeps: int = 30
    sweep_tolerance: float = 1e-5
    alias_margin_db: float = 0.5
    range_oversample: int = 2
    rate_oversample: int = 2

    def __post_init__(self) -> None:
        if self.kind not in CFAR_KINDS:
            raise ValueError(f"kind must be one of {CFAR_KINDS}, got {self.kind!r}")
        if not (isinstance(self.pfa, float) and 1e-12 <= self.pfa <= 0.1):
            raise ValueError(f"pfa must be a float in [1e-12, 0.1], got {self.pfa!r}")
        for name, lo, hi in (("guard_rate_cells", 0, 16), ("guard_range_cells", 0, 32),
                             ("train_rate_cells", 1, 16), ("train_range_cells", 1, 32),
                             ("max_passes", 1, 64), ("max_detections", 1, 256),
                             ("max_sweeps", 1, 200)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        for name in ("range_oversample", "rate_oversample"):
            if getattr(self, name) != 2:
                raise ValueError(f"{name} must be 2 (the CFAR parity scheme assumes 2x oversampling)")
        if not (isinstance(self.sweep_tolerance, float) and 0.0 < self.sweep_tolerance <= 0.1):
            raise ValueError(f"sweep_tolerance must be a float in (0, 0.1] grid steps, got {self.sweep_tolerance!r}")
        for name in ("same_pass_window_db", "alias_margin_db"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 40.0):
                raise ValueError(f"{name} must be in [0, 40] dB, got {v!r}")


# --------------------------------------------------------------------------- CFAR
def ca_cfar_alpha(n_train, pfa: float) -> np.ndarray:
    """CA-CFAR factor ``alpha = N (Pfa^(-1/N) - 1)`` (square law, exponential noise).

    The threshold is ``alpha * mean(train)``; then ``P(X > T) = (1 + alpha/N)^-N = Pfa``
    exactly for ``N`` independent exponential training cells. ``n_train`` ``[...]``.
    """
    n = np.asarray(n_train, dtype=np.float64)
    return n * (pfa ** (-1.0 / np.maximum(n, 1.0)) - 1.0)


def _box_sum(x: np.ndarray, h_rate: int, h_range: int) -> np.ndarray:
    """Sum over a ``(2 h_rate + 1) x (2 h_range + 1)`` box of ``[P, D, K]``: rate axis
    zero-padded (cut at the edges), range axis circular."""
    p, d, k = x.shape
    xr = np.concatenate([x[:, :, k - h_range:], x, x[:, :, :h_range + 1]], axis=2) if h_range else \
        np.concatenate([x, x[:, :, :1]], axis=2)
    c = np.cumsum(xr, axis=2)
    c = np.concatenate([np.zeros((p, d, 1), c.dtype), c], axis=2)
    s = c[:, :, 2 * h_range + 1:2 * h_range + 1 + k] - c[:, :, :k]
    c = np.cumsum(np.pad(s, ((0, 0), (h_rate + 1, h_rate), (0, 0))), axis=1)
    return c[:, 2 * h_rate + 1:, :] - c[:, :d, :]


def _box_sum_fast(x: np.ndarray, h_rate: int, h_range: int) -> np.ndarray:
    """:func:`_box_sum` by running sums (``scipy.ndimage.uniform_filter1d``, double
    accumulators, output in ``x``'s dtype): same boxes, same edges (rate zero-padded,
    range circular), about 4x faster on ``[4P, D/2, K/2]`` float32."""
    s = ndimage.uniform_filter1d(x, 2 * h_range + 1, axis=2, mode="wrap")
    s = ndimage.uniform_filter1d(s, 2 * h_rate + 1, axis=1, mode="constant", cval=0.0)
    return s * float((2 * h_range + 1) * (2 * h_rate + 1))


@lru_cache(maxsize=16)
def _cfar_factor(shape: tuple[int, int], cfg: CfarConfig) -> np.ndarray:
    """``alpha / N`` per cell of one parity sub-grid ``[D/2, K/2]`` (edges: fewer cells)."""
    go, gk = cfg.guard_rate_cells, cfg.guard_range_cells
    to, tk = go + cfg.train_rate_cells, gk + cfg.train_range_cells
    ones = np.ones((1,) + shape)
    n = (_box_sum(ones, to, tk) - _box_sum(ones, go, gk))[0]
    f = ca_cfar_alpha(n, cfg.pfa) / n
    f.flags.writeable = False
    return f


def cfar_threshold(power: np.ndarray, cfg: CfarConfig) -> np.ndarray:
    """CA-CFAR threshold ``[P, D, K]`` for a square-law map ``power`` ``[P, D, K]``
    (2x oversampled on both axes, ``D`` and ``K`` even; training cells of the CUT's
    parity, module doc)."""
    p, d, k = power.shape
    if d % 2 or k % 2:
        raise ValueError(f"map dimensions must be even (2x oversampled), got {power.shape}")
    go, gk = cfg.guard_rate_cells, cfg.guard_range_cells
    to, tk = go + cfg.train_rate_cells, gk + cfg.train_range_cells
    # [P, D, K] -> [P, 2, 2, D/2, K/2]: the four parity sub-grids as one batch
    sub = power.reshape(p, d // 2, 2, k // 2, 2).transpose(0, 2, 4, 1, 3).reshape(4 * p, d // 2, k // 2)
    train = _box_sum_fast(sub, to, tk) - _box_sum_fast(sub, go, gk)
    thr = train * _cfar_factor((d // 2, k // 2), cfg)
    return thr.reshape(p, 2, 2, d // 2, k // 2).transpose(0, 3, 1, 4, 2).reshape(p, d, k)


def local_max(power: np.ndarray) -> np.ndarray:
    """``[P, D, K] bool``: >= every 3 x 3 neighbour (range circular, rate edges cut)."""
    m = np.ones(power.shape, dtype=bool)
    padded = np.pad(power, ((0, 0), (1, 1), (0, 0)), constant_values=-np.inf)
    for dd in (-1, 0, 1):
        rows = padded[:, 1 + dd:1 + dd + power.shape[1], :]
        for dk in (-1, 0, 1):
            if dd == 0 and dk == 0:
                continue
            m &= power >= np.roll(rows, -dk, axis=2)
    return m


def local_max_at(power: np.ndarray, pi: np.ndarray, di: np.ndarray, ki: np.ndarray) -> np.ndarray:
    """:func:`local_max` evaluated only at the cells ``(pi, di, ki)`` ``[C]`` (e.g. the CFAR
    crossings, a few per map): ``[C] bool``, same rule (range circular, rate edges cut)."""
    n_rate, n_range = power.shape[1], power.shape[2]
    p0 = power[pi, di, ki]
    ok = np.ones(pi.shape, dtype=bool)
    for dd in (-1, 0, 1):
        d2 = di + dd
        inside = (d2 >= 0) & (d2 < n_rate)
        d2c = np.clip(d2, 0, n_rate - 1)
        for dk in (-1, 0, 1):
            if dd == 0 and dk == 0:
                continue
            ok &= ~inside | (p0 >= power[pi, d2c, (ki + dk) % n_range])
    return ok

