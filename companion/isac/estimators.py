"""Range and range-rate estimators for the DM-RS radar channel matrix (eq. 27-30 and refined).

Input: the channel matrix of eq. (26), ``[M_J, N_J] complex`` (rows: DM-RS symbols at
their true indices, columns: DM-RS subcarriers), or a batch ``[P, M_J, N_J]`` (one
per UAV). Phase model and Doppler sign ``s`` in :mod:`companion.isac.dmrs`; every
estimator returns the physical range rate ``d(range)/dt`` (positive receding).

``method="paper"``, eq. (27)-(30) as printed
    ``N_J``-point IFFT over the DM-RS subcarriers of every symbol and ``M_J``-point
    FFT over the DM-RS symbols of every subcarrier (the 40 symbols are treated as if
    evenly spaced, as the paper does); the paper does not say how the per-column /
    per-row peaks are combined, we take the peak of the power summed over columns
    (rows). Range and range rate from the peak indices by eq. (29)-(30); FFT
    indices ``>= M_J/2`` are negative range rates. With ``convention="physical"``
    the symbol-axis transform is conjugated so the result is the physical range
    rate (eq. 28 assumes the "paper" sign). Variances: quantisation ``bin^2 / 12``.

``method="refined"`` (default)
    Maximum likelihood for a single target with unknown complex gain: maximise the
    2-D periodogram ``|sum_mn z_mn exp(j(alpha_n r + s beta_m r_dot))|^2`` at the
    true subcarrier indices and symbol times. Coarse search: zero-padded FFT over
    the subcarrier comb (``range_oversample`` x) times a DFT matrix at the true
    non-uniform symbol times over the unambiguous range-rate region
    (``rate_oversample`` x the resolution ``1 / (span Ts)``); parabolic
    interpolation of the peak; then ``newton_iterations`` Newton steps on the
    concentrated likelihood (centred indices, exact gradient and Hessian). All
    vectorised over the batch (processed in chunks of 8). The coarse search runs in
    single precision (it only has to find the peak; Newton runs in double), with
    BLAS pinned to one thread for the call. Variances: the CRLB
    (:mod:`companion.isac.crlb`) at the estimated SNR.

SNR estimate (both methods): matched-filter gain ``|b|^2 = |s|^2 / (M_J N_J)^2``
at the estimate, noise from the residual ``(sum |z|^2 - |s|^2 / (M_J N_J)) /
(M_J N_J - 2)``, noise bias removed, clipped to the accepted SNR range.

Range is exactly periodic with ``max_range_m``: estimates are reported in
``[0, max_range_m)``. Range rate is not periodic at the region edge and is not
wrapped (near the edge an estimate may fall just outside by noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.fft

from companion.constants import SPEED_OF_LIGHT_MPS
from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig, doppler_sign
from companion.isac.snr import SNR_DB_LIMITS
from companion.records import RangeDopplerReport, UavState

METHODS: tuple[str, ...] = ("refined", "paper")

#: Batch chunk processed at once (the coarse periodogram is [chunk, D, K] complex).
_CHUNK: int = 8

#: Extra range-rate grid points searched beyond each edge of the unambiguous region.
_RATE_GRID_MARGIN: int = 2


@dataclass(frozen=True)
class RangeDopplerEstimate:
    """One range / range-rate estimate of one channel matrix.

    ``range_m`` in ``[0, max_range_m)``; ``range_rate_mps`` = d(range)/dt (positive
    receding); ``snr_db`` the estimated per-RE SNR; variances the estimator's own
    figures (CRLB at ``snr_db`` for ``refined``, ``bin^2/12`` for ``paper``).
    """

    range_m: float
    range_rate_mps: float
    snr_db: float
    range_var_m2: float
    range_rate_var_m2ps2: float
    method: str

    def to_report(self, state: UavState, *, time_s: float | None = None) -> RangeDopplerReport:
        """The boundary record for fusion; see :func:`to_report`."""
        return to_report(self, state, time_s=time_s)


@dataclass(frozen=True)
class RangeDopplerBatch:
    """Batched estimates, ``[P] float64`` each (same fields as :class:`RangeDopplerEstimate`)."""

    range_m: np.ndarray
    range_rate_mps: np.ndarray
    snr_db: np.ndarray
    range_var_m2: np.ndarray
    range_rate_var_m2ps2: np.ndarray
    method: str

    def __len__(self) -> int:
        return int(self.range_m.shape[0])

    def __getitem__(self, i: int) -> RangeDopplerEstimate:
        return RangeDopplerEstimate(float(self.range_m[i]), float(self.range_rate_mps[i]),
                                    float(self.snr_db[i]), float(self.range_var_m2[i]),
                                    float(self.range_rate_var_m2ps2[i]), self.method)

    def records(self) -> tuple[RangeDopplerEstimate, ...]:
        return tuple(self[i] for i in range(len(self)))


def to_report(estimate: RangeDopplerEstimate, state: UavState, *,
              time_s: float | None = None) -> RangeDopplerReport:
    """Combine an estimate with the sensing UAV's own navigation state into a report.

    ``time_s`` defaults to ``state.time_s`` (the sensing instant, the start of the
    1.25 ms DM-RS frame). Units and sign conventions are unchanged.
    """
    if not isinstance(estimate, RangeDopplerEstimate):
        raise ValueError(f"estimate must be a RangeDopplerEstimate, got {type(estimate).__name__}")
    if not isinstance(state, UavState):
        raise ValueError(f"state must be a UavState, got {type(state).__name__}")
    return RangeDopplerReport(
        uav_id=state.uav_id,
        time_s=state.time_s if time_s is None else time_s,
        range_m=estimate.range_m,
        range_rate_mps=estimate.range_rate_mps,
        range_var_m2=estimate.range_var_m2,
        range_rate_var_m2ps2=estimate.range_rate_var_m2ps2,
        snr_db=estimate.snr_db,
        sensor_position_enu_m=state.position_enu_m,
        sensor_velocity_enu_mps=state.velocity_enu_mps,
        estimator=estimate.method,
    )


# --------------------------------------------------------------------------- validation
def _check_channels(channels, config: DmrsConfig, batched: bool) -> np.ndarray:
    z = np.asarray(channels)
    if not (np.issubdtype(z.dtype, np.complexfloating) or np.issubdtype(z.dtype, np.floating)):
        raise ValueError(f"channel must be a complex array, got dtype {z.dtype}")
    want = config.channel_shape
    if batched:
        if z.ndim != 3 or z.shape[1:] != want or z.shape[0] < 1:
            raise ValueError(f"channels must have shape [P, {want[0]}, {want[1]}] (P >= 1), got {z.shape}")
    elif z.shape != want:
        raise ValueError(f"channel must have shape {want} ([M_J, N_J]), got {z.shape}")
    z = z.astype(np.complex128, copy=False)
    if not np.all(np.isfinite(z)):
        raise ValueError("channel samples must be finite (found NaN or inf)")
    energy = np.sum(np.abs(z) ** 2, axis=(-2, -1))
    if np.any(energy == 0.0):
        raise ValueError("channel has zero energy (all samples are 0)")
    return z


def _check_config(config) -> DmrsConfig:
    if config is None:
        return DmrsConfig.paper_table1()
    if not isinstance(config, DmrsConfig):
        raise ValueError(f"config must be a DmrsConfig, got {type(config).__name__}")
    return config


def _check_int(name: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= int(v) <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


# --------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class _Plan:
    a_c: np.ndarray          # [N_J] centred alpha, rad/m
    b_c: np.ndarray          # [M_J] centred s*beta, rad/(m/s)
    n_fft: int               # range FFT length over the comb index
    range_step_m: float      # range grid step
    rates_mps: np.ndarray    # [D] range-rate grid
    rate_step_mps: float
    rate_dft64: np.ndarray   # [D, M_J] exp(+j b_c v_d), complex64
    comb: bool               # subcarriers are a uniform comb of 2
    a_pow: np.ndarray        # [N_J, 3] a_c^0, a_c^1, a_c^2
    b_pow: np.ndarray        # [M_J, 3] b_c^0, b_c^1, b_c^2


@lru_cache(maxsize=32)
def _plan(config: DmrsConfig, convention: str, range_oversample: int, rate_oversample: int) -> _Plan:
    s = doppler_sign(convention)
    a = config.range_phase_rad_per_m
    b = s * config.range_rate_phase_rad_per_mps
    a_c = a - a.mean()
    b_c = b - b.mean()
    q = config.dmrs_subcarrier_indices
    comb = bool(np.all(np.diff(q) == 2))
    n_fft = range_oversample * q.size
    range_step = config.max_range_m / n_fft
    w = config.dmrs_symbol_indices
    span_s = (w[-1] - w[0] + 1) * config.symbol_duration_s
    resolution_mps = SPEED_OF_LIGHT_MPS / (2.0 * config.carrier_frequency_hz * span_s)
    vmax = config.max_range_rate_mps
    n_rate = int(math.ceil(2.0 * vmax / resolution_mps * rate_oversample))
    step = 2.0 * vmax / n_rate
    # two extra grid points beyond each edge so that a target at the edge of the
    # region still has its peak inside the grid (no grating lobe lies that close)
    rates = -vmax + step * np.arange(-_RATE_GRID_MARGIN, n_rate + _RATE_GRID_MARGIN)
    # (left writeable: numpy's matmul skips BLAS for read-only operands, 100x slower)
    dft = np.exp(1j * np.outer(rates, b_c)).astype(np.complex64)
    a_pow = np.stack([np.ones_like(a_c), a_c, a_c**2], axis=-1)
    b_pow = np.stack([np.ones_like(b_c), b_c, b_c**2], axis=-1)
    return _Plan(a_c, b_c, n_fft, range_step, rates, step, dft, comb, a_pow, b_pow)


# --------------------------------------------------------------------------- helpers
@lru_cache(maxsize=1)
def _blas_controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _single_thread_blas():
    """Context: BLAS limited to one thread (restored on exit).

    The products here are small ([82, 40] x [40, 256]); multi-threaded OpenBLAS on
    them is 10-100x slower than one thread when the cores are shared.
    """
    return _blas_controller().limit(limits=1, user_api="blas")


def _matched(z: np.ndarray, plan: _Plan, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``[P]`` matched-filter sum ``s = sum_mn z exp(j(a_c r + b_c v))``."""
    u = np.exp(1j * r[:, None] * plan.a_c)                  # [P, N]
    e = np.exp(1j * v[:, None] * plan.b_c)                  # [P, M]
    return np.einsum("pm,pmn,pn->p", e, z, u, optimize=False)


def _snr_db(z: np.ndarray, s: np.ndarray) -> np.ndarray:
    n_el = z.shape[-1] * z.shape[-2]
    energy = np.sum(z.real**2 + z.imag**2, axis=(-2, -1))
    s2 = s.real**2 + s.imag**2
    noise = np.maximum((energy - s2 / n_el) / (n_el - 2), 1e-16 * energy / n_el)
    sig = s2 / n_el**2 - noise / n_el
    snr = np.maximum(sig, 1e-12 * noise) / noise
    lo, hi = SNR_DB_LIMITS
    return np.clip(10.0 * np.log10(snr), lo, hi)


def _coarse_map(z: np.ndarray, plan: _Plan) -> np.ndarray:
    """Zero-padded 2-D periodogram grid ``[P, D, K] complex64``: FFT over the comb
    (``plan.n_fft`` points, range ``k * plan.range_step_m``), DFT at the true symbol
    times (rate ``plan.rates_mps[d]``). Single precision: it only locates peaks."""
    if not plan.comb:  # pragma: no cover - DmrsConfig always builds a comb of 2
        raise ValueError("refined estimator needs a comb-of-2 subcarrier set")
    y = scipy.fft.ifft(z.astype(np.complex64), n=plan.n_fft, axis=-1)  # [P, M, K]
    return plan.rate_dft64 @ y                                        # [P, D, K]


def _newton_step(sm: np.ndarray, plan: _Plan, r: np.ndarray, v: np.ndarray):
    """One Newton step on ``|s(r, v)|^2`` from the weighted sums ``sm`` ``[P, 3, 3]``,
    ``sm[:, i, l] = sum_mn z_mn b_c^i a_c^l exp(j(a_c r + b_c v))`` (``s = sm[:, 0, 0]``).

    Returns the new ``(r, v)``; steps clipped to one grid step, non-concave points stay.
    """
    s = sm[:, 0, 0]
    s_r, s_v = 1j * sm[:, 0, 1], 1j * sm[:, 1, 0]
    s_rr, s_vv, s_rv = -sm[:, 0, 2], -sm[:, 2, 0], -sm[:, 1, 1]
    sc = np.conj(s)
    g_r = 2.0 * np.real(sc * s_r)
    g_v = 2.0 * np.real(sc * s_v)
    h_rr = 2.0 * np.real(np.abs(s_r) ** 2 + sc * s_rr)
    h_vv = 2.0 * np.real(np.abs(s_v) ** 2 + sc * s_vv)
    h_rv = 2.0 * np.real(np.conj(s_r) * s_v + sc * s_rv)
    det = h_rr * h_vv - h_rv**2
    concave = (h_rr < 0.0) & (det > 0.0)
    safe = np.where(concave, det, 1.0)
    step_r = np.where(concave, -(h_vv * g_r - h_rv * g_v) / safe, 0.0)
    step_v = np.where(concave, -(-h_rv * g_r + h_rr * g_v) / safe, 0.0)
    return (r + np.clip(step_r, -plan.range_step_m, plan.range_step_m),
            v + np.clip(step_v, -plan.rate_step_mps, plan.rate_step_mps))


def _newton(z: np.ndarray, plan: _Plan, r: np.ndarray, v: np.ndarray, iterations: int):
    """Newton steps on the concentrated likelihood ``|s(r, v)|^2`` of ``z`` ``[P, M, N]``.

    Returns ``(r, v, s)``: the refined range / rate ``[P]`` and the matched sum ``s`` of
    the last iterate before its final (converged) step (``_matched`` if no iterations).
    Steps are clipped to one grid step; non-concave points do not move.
    """
    a_pow, b_pow = plan.a_pow, plan.b_pow                                       # [N, 3], [M, 3]
    sm = None
    for _ in range(iterations):
        u = np.exp(1j * r[:, None] * plan.a_c)[:, :, None] * a_pow          # [P, N, 3]
        e = np.exp(1j * v[:, None] * plan.b_c)[:, :, None] * b_pow          # [P, M, 3]
        zu = z @ u                                                          # [P, M, 3]
        sm = e.transpose(0, 2, 1) @ zu                                      # [P, 3, 3]
        r, v = _newton_step(sm, plan, r, v)
    s = sm[:, 0, 0] if sm is not None else _matched(z, plan, r, v)
    return r, v, s


def _refined(z: np.ndarray, config: DmrsConfig, convention: str, range_oversample: int,
             rate_oversample: int, newton_iterations: int):
    plan = _plan(config, convention, range_oversample, rate_oversample)
    p = z.shape[0]
    # coarse 2-D periodogram: FFT over the comb, DFT at the true symbol times
    grid = _coarse_map(z, plan)
    pw = np.abs(grid)            # peak and parabolic fit on the magnitude
    n_rate, n_range = pw.shape[1], pw.shape[2]
    flat = pw.reshape(p, -1).argmax(axis=1)
    d, k = np.divmod(flat, n_range)
    ar = np.arange(p)
    p0 = pw[ar, d, k]
    # parabolic interpolation: range axis is circular, rate axis is not
    pm, pp = pw[ar, d, (k - 1) % n_range], pw[ar, d, (k + 1) % n_range]
    den = pm - 2.0 * p0 + pp
    dk = np.where(den < 0.0, 0.5 * (pm - pp) / np.where(den < 0.0, den, -1.0), 0.0)
    dk = np.clip(dk, -0.5, 0.5)
    inner = (d > 0) & (d < n_rate - 1)
    dm1 = pw[ar, np.maximum(d - 1, 0), k]
    dp1 = pw[ar, np.minimum(d + 1, n_rate - 1), k]
    den = dm1 - 2.0 * p0 + dp1
    ok = inner & (den < 0.0)
    dd = np.where(ok, 0.5 * (dm1 - dp1) / np.where(ok, den, -1.0), 0.0)
    dd = np.clip(dd, -0.5, 0.5)
    # grid point k corresponds to the uncentred range phase; centring only
    # rotates the sum by a constant phase, so the same r applies.
    r = (k + dk) * plan.range_step_m
    v = plan.rates_mps[d] + dd * plan.rate_step_mps
    # Newton on the concentrated likelihood P(r, v) = |s(r, v)|^2; s of the last
    # iterate (before its final, converged step) serves the SNR estimate
    r, v, s = _newton(z, plan, r, v, newton_iterations)
    snr_db = _snr_db(z, s)
    var_r, var_v = range_rate_crlb(config, snr_db)
    r = np.mod(r, config.max_range_m)
    return r, v, snr_db, np.asarray(var_r), np.asarray(var_v)


def _paper(z: np.ndarray, config: DmrsConfig, convention: str):
    nj, mj = config.n_dmrs_subcarriers, config.n_dmrs_symbols
    q = config.dmrs_subcarrier_indices.astype(np.float64)
    w = config.dmrs_symbol_indices.astype(np.float64)
    n = np.arange(nj, dtype=np.float64)
    m = np.arange(mj, dtype=np.float64)
    # eq. (27): N_J-point IFFT over the DM-RS subcarriers of every symbol (column w)
    rng_spec = np.fft.ifft(z, axis=-1)
    l_idx = np.argmax(np.sum(np.abs(rng_spec) ** 2, axis=-2), axis=-1)
    # eq. (28): M_J-point FFT over the DM-RS symbols of every subcarrier (row q);
    # the "physical" sign needs the conjugate kernel.
    if doppler_sign(convention) < 0:
        dop_spec = np.fft.fft(z, axis=-2)
    else:
        dop_spec = np.fft.ifft(z, axis=-2)
    d_idx = np.argmax(np.sum(np.abs(dop_spec) ** 2, axis=-1), axis=-1)
    d_signed = np.where(d_idx >= (mj + 1) // 2, d_idx - mj, d_idx)
    c = SPEED_OF_LIGHT_MPS
    range_bin = c * np.sum(n**2) / (2.0 * nj * config.subcarrier_spacing_hz * np.sum(n * q))   # eq. (29)
    rate_bin = c * np.sum(m**2) / (2.0 * mj * config.symbol_duration_s
                                  * config.carrier_frequency_hz * np.sum(m * w))             # eq. (30)
    r = l_idx * range_bin
    v = d_signed * rate_bin
    a = config.range_phase_rad_per_m
    b = doppler_sign(convention) * config.range_rate_phase_rad_per_mps
    # SNR at the paper's estimate (uncentred phases: |s| is the same)
    u = np.exp(1j * np.outer(r, a - a.mean()))
    e = np.exp(1j * np.outer(v, b - b.mean()))
    s = np.einsum("pm,pmn,pn->p", e, z, u)
    snr_db = _snr_db(z, s)
    ones = np.ones_like(r, dtype=np.float64)
    return (r.astype(np.float64), v.astype(np.float64), snr_db,
            ones * range_bin**2 / 12.0, ones * rate_bin**2 / 12.0)


# --------------------------------------------------------------------------- public API
def estimate_arrays(channels, config: DmrsConfig | None = None, method: str = "refined", *,
                    convention: str = "physical", range_oversample: int = 2,
                    rate_oversample: int = 2, newton_iterations: int = 3) -> RangeDopplerBatch:
    """Estimate range and range rate for a batch ``[P, M_J, N_J]`` of channel matrices.

    Returns a :class:`RangeDopplerBatch` (``[P]`` arrays). ``method`` is "refined"
    (default) or "paper" (module docstring); ``convention`` the Doppler sign of the
    channel ("physical" default, or "paper" for eq. 26 as printed). Oversampling
    factors and the Newton iteration count only affect "refined".
    Raises ``ValueError`` naming the problem on a bad shape, non-finite samples,
    a zero channel, or an unknown method / convention / option.
    """
    config = _check_config(config)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    doppler_sign(convention)
    range_oversample = _check_int("range_oversample", range_oversample, 1, 64)
    rate_oversample = _check_int("rate_oversample", rate_oversample, 1, 64)
    newton_iterations = _check_int("newton_iterations", newton_iterations, 0, 50)
    z = _check_channels(channels, config, batched=True)
    parts = []
    with _single_thread_blas():
        for i in range(0, z.shape[0], _CHUNK):      # bounded memory for large batches
            zc = z[i:i + _CHUNK]
            if method == "refined":
                parts.append(_refined(zc, config, convention, range_oversample, rate_oversample,
                                      newton_iterations))
            else:
                parts.append(_paper(zc, config, convention))
    out = [np.concatenate([np.atleast_1d(np.asarray(p[j], dtype=np.float64)) for p in parts])
           for j in range(5)]
    return RangeDopplerBatch(*out, method=method)


def estimate_batch(channels, config: DmrsConfig | None = None, method: str = "refined",
                   **options) -> tuple[RangeDopplerEstimate, ...]:
    """Batched form over UAVs: ``[P, M_J, N_J]`` -> ``P`` records (see :func:`estimate_arrays`)."""
    return estimate_arrays(channels, config, method, **options).records()


def estimate(channel, config: DmrsConfig | None = None, method: str = "refined",
             **options) -> RangeDopplerEstimate:
    """Estimate range and range rate of one ``[M_J, N_J]`` channel matrix (see :func:`estimate_arrays`)."""
    config = _check_config(config)
    z = _check_channels(channel, config, batched=False)
    return estimate_arrays(z[None], config, method, **options)[0]
