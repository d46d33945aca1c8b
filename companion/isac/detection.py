"""Label-free multi-target detection on the DM-RS range-Doppler map (issue 14, item 2).

Input: the channel matrices of eq. (26) of P UAVs, ``[P, M_J, N_J] complex``, each
the sum of every reflector in view (:func:`sitl.echo.synthesize_scene`). Output: a
:class:`DetectionBatch`, an unlabelled detection list per sensor (range, range
rate, SNR, CRLB variances, alias flags). No truth, no object identity.

Chain (one vectorised pass over all UAVs per step):

1. Map: the zero-padded periodogram grid of the ``refined`` estimator
   (:func:`companion.isac.estimators._coarse_map`, same plan, same cells: range
   step ``max_range_m / (2 N_J)``, rate step about half the resolution).
2. CA-CFAR (cell averaging, square-law, exponential noise): for the cell under test
   the training cells are those of the same parity on both axes (the grid is
   oversampled 2x, so same-parity cells sit one resolution cell apart and are
   nearly independent), inside a window of ``guard + train`` resolution cells per
   side minus the guard box. Threshold ``T = alpha / N * sum(train)`` with
   ``alpha = N (Pfa^(-1/N) - 1)`` (REFERENCE.md), ``N`` counted per cell (the rate
   axis is cut at its edges, the range axis is circular). A detection is a local
   maximum (3 x 3) above ``T``.
3. Successive cancellation: per pass, every UAV takes the candidates within
   ``same_pass_window_db`` of its strongest (above the -5 dB Doppler grating lobe
   of the pos3 pattern, so a pass never accepts a lobe of its own strongest
   target); their fitted echoes are subtracted from the channel, the map of the
   residual is recomputed and CFAR runs again (so sidelobes of strong friends
   vanish instead of being detected, and weak targets masked in the training cells
   re-appear), at most ``max_passes`` times.
4. Joint ML refinement after every pass (:func:`_joint_refine`): parallel Newton
   sweeps, the estimator's step (:func:`companion.isac.estimators._newton_step`)
   on each detection's own residual (the other echoes of its sensor at their
   current fits, computed from separable cross sums, no per-detection copies),
   until nothing moves by ``sweep_tolerance`` grid steps. Close peaks do not bias
   each other, and a strong echo leaves no residual above the noise. Then each
   detection must pass the known-noise test at the design Pfa and must not
   duplicate a stronger one within half a resolution cell (:func:`_validated`).
5. SNR: ``|g|^2 / sigma^2`` with ``sigma^2`` from the final residual energy
   (``M_J N_J - 2 K`` degrees of freedom), noise bias removed, clipped to the
   accepted range. Variances: the single-target CRLB at that SNR (deviation: close
   peaks have a larger true bound).
6. Alias flags. Rate: the matched power at the detection's range over the whole
   exact Doppler period ``c / (2 fc Ts)`` outside the unambiguous region; if an
   outside rate fits within ``alias_margin_db`` of the inside one (or better), or
   the estimate lies outside the region, the detection is ``rate_alias``; if the
   outside rate fits better it is the reported ``range_rate_mps`` (the ML over the
   period) and the inside one goes to ``alt_range_rate_mps``. Range: a folded echo
   is exactly identical to an in-range one (comb of 2); with
   ``range_alias_snr_model`` (the SNR of the weakest plausible reflector vs range,
   e.g. ``RadarEquationSnr(rcs_m2=0.01)``) a detection weaker than that model at its
   range is ``range_alias`` (too weak to be that close). Both set ``possibly_aliased``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.constants import SPEED_OF_LIGHT_MPS
from companion.isac.cfar import CfarConfig, cfar_threshold, local_max
from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig, doppler_sign
from companion.isac.estimators import (RangeDopplerEstimate, _check_channels, _check_config,
                                       _coarse_map, _newton_step, _plan, _single_thread_blas)
from companion.isac.snr import SNR_DB_LIMITS, SnrModel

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


# --------------------------------------------------------------------------- fitting
def _echo(plan, r, v, g) -> tuple[np.ndarray, np.ndarray]:
    """Fitted echo ``g exp(-j(a_c r + b_c v))``: rate and range factors ``[C, M]``, ``[C, N]``."""
    return g[:, None] * np.exp(-1j * v[:, None] * plan.b_c), np.exp(-1j * r[:, None] * plan.a_c)


def _sums(z: np.ndarray, plan, sen: np.ndarray, r, v):
    """Newton sums of every detection without forming per-detection residual copies.

    Returns ``(data, cross, same)``: ``data[k, i, l] = sum_mn z[sen_k] b_c^i a_c^l
    exp(j(a_c r_k + b_c v_k))`` ``[C, 3, 3]`` (one matmul per batch), ``cross[k, i, l, j]``
    the same sums of the unit echo ``exp(-j(a_c r_j + b_c v_j))`` ``[C, 3, 3, C]``
    (separable: rank-1 echoes), and ``same`` ``[C, C]`` (same sensor). The sums of
    detection ``k``'s own residual are ``data - sum_{j != k, same} g_j cross[..., j]``.
    """
    c = sen.size
    n, m = plan.a_c.size, plan.b_c.size
    ur = np.exp(1j * r[:, None] * plan.a_c)                                 # [C, N]
    ev = np.exp(1j * v[:, None] * plan.b_c)                                 # [C, M]
    u = ur[:, :, None] * plan.a_pow                                         # [C, N, 3]
    e = ev[:, :, None] * plan.b_pow                                         # [C, M, 3]
    # data part: detections grouped by sensor into a padded [S, N, 3 Cmax] block, one matmul
    order = np.argsort(sen, kind="stable")
    ss = sen[order]
    sens, start, cnt = np.unique(ss, return_index=True, return_counts=True)
    slot = np.arange(c) - np.repeat(start, cnt)
    grp = np.repeat(np.arange(sens.size), cnt)
    ub = np.zeros((sens.size, cnt.max(), n, 3), dtype=np.complex128)
    ub[grp, slot] = u[order]
    zu = z[sens] @ ub.transpose(0, 2, 1, 3).reshape(sens.size, n, -1)      # [S, M, 3 Cmax]
    zu = zu.reshape(sens.size, m, cnt.max(), 3)[grp, :, slot]               # [C, M, 3] (sorted)
    data = np.empty((c, 3, 3), dtype=np.complex128)
    data[order] = e[order].transpose(0, 2, 1) @ zu
    em = e.transpose(0, 2, 1) @ np.conj(ev).T                               # [C, 3, C] (k, i, j)
    un = u.transpose(0, 2, 1) @ np.conj(ur).T                               # [C, 3, C] (k, l, j)
    cross = em[:, :, None, :] * un[:, None, :, :]                           # [C, 3, 3, C]
    return data, cross, sen[:, None] == sen[None, :]


def _gains(data, cross, same) -> np.ndarray:
    """Least-squares complex gains of all echoes at fixed ``(r, v)`` ``[C]``: per sensor
    ``(E^H E) g = E^H z`` (block-diagonal Gram matrix from the cross sums, a tiny ridge
    keeps unresolved pairs finite); exact where parallel updates would oscillate."""
    c = data.shape[0]
    gram = np.where(same, cross[:, 0, 0, :], 0.0)
    ridge = 1e-9 * np.real(np.trace(gram)) / max(c, 1)
    return np.linalg.solve(gram + ridge * np.eye(c), data[:, 0, 0])


def _own_sums(data, cross, same, g) -> np.ndarray:
    """``[C, 3, 3]`` Newton sums of each detection's own residual (other echoes of its sensor removed)."""
    w = np.where(same & ~np.eye(same.shape[0], dtype=bool), g[None, :], 0.0)
    return data - np.einsum("kilj,kj->kil", cross, w)


def _validated(resid, plan, sen, r, v, g, pfa: float) -> np.ndarray:
    """``[C] bool``: keep a fitted detection only if it is still a detection after the
    joint fit and is not a duplicate.

    Test: its matched power against the residual noise, ``|g|^2 M_J N_J / sigma^2``,
    exceeds ``-ln(pfa)`` (the known-noise threshold of a square-law cell, the CFAR's
    design Pfa); a candidate started on a sidelobe of a stronger peak decays to noise
    once that peak is fitted and fails it. Duplicates: of two detections of one sensor
    closer than half a resolution cell on both axes only the stronger stays.
    """
    n_el = plan.a_c.size * plan.b_c.size
    sigma2 = np.sum(resid.real**2 + resid.imag**2, axis=(1, 2)) / n_el          # [P]
    pw = np.abs(g) ** 2
    keep = pw * n_el / np.maximum(sigma2[sen], 1e-300) > -math.log(pfa)
    res_r, res_v = 2.0 * plan.range_step_m, 2.0 * plan.rate_step_mps
    period = plan.n_fft * plan.range_step_m
    dr = np.abs(r[:, None] - r[None, :]) % period
    dr = np.minimum(dr, period - dr)
    close = (sen[:, None] == sen[None, :]) & (dr < 0.5 * res_r) \
        & (np.abs(v[:, None] - v[None, :]) < 0.5 * res_v)
    weaker = close & ((pw[:, None] < pw[None, :])
                      | ((pw[:, None] == pw[None, :]) & (np.arange(sen.size)[:, None] > np.arange(sen.size)[None, :])))
    return keep & ~np.any(weaker, axis=1)


def _joint_refine(z, plan, sen, r, v, g, max_sweeps: int, tol: float):
    """Joint ML refinement of all detections (module doc step 4).

    Each sweep: least-squares gains of all echoes of a sensor at the current
    positions (:func:`_gains`), then every detection takes one Newton step on its own
    residual. Stops when no estimate moves by more than ``tol`` grid steps. Returns
    ``(r, v, g)`` (``g`` the gains at the final positions; the input ``g`` is unused).
    """
    if sen.size == 0:
        return r, v, g
    for _ in range(max_sweeps):
        data, cross, same = _sums(z, plan, sen, r, v)
        g = _gains(data, cross, same)
        r2, v2 = _newton_step(_own_sums(data, cross, same, g), plan, r, v)
        moved = max(np.max(np.abs(r2 - r)) / plan.range_step_m,
                    np.max(np.abs(v2 - v)) / plan.rate_step_mps)
        r, v = r2, v2
        if moved < tol:
            break
    data, cross, same = _sums(z, plan, sen, r, v)
    return r, v, _gains(data, cross, same)


@dataclass(frozen=True)
class _AliasPlan:
    rates_mps: np.ndarray     # [V] rates outside the region over one exact period
    dft: np.ndarray           # [V, M] exp(+j b_c v)


_ALIAS_PLANS: dict = {}


def _alias_plan(config: DmrsConfig, plan, convention: str) -> _AliasPlan:
    key = (config, convention, plan.rate_step_mps)
    if key not in _ALIAS_PLANS:
        period = SPEED_OF_LIGHT_MPS / (2.0 * config.carrier_frequency_hz * config.symbol_duration_s)
        vmax = config.max_range_rate_mps
        guard = 2.0 * plan.rate_step_mps
        v = np.arange(-period / 2.0, period / 2.0, plan.rate_step_mps)
        v = v[np.abs(v) > vmax + guard]
        _ALIAS_PLANS[key] = _AliasPlan(v, np.exp(1j * np.outer(v, plan.b_c)))
    return _ALIAS_PLANS[key]


# --------------------------------------------------------------------------- public API
def detect(channels, config: DmrsConfig | None = None, cfar: CfarConfig | None = None, *,
           convention: str = "physical",
           range_alias_snr_model: SnrModel | None = None) -> DetectionBatch:
    """Detect every reflector in a batch of channel matrices ``[P, M_J, N_J]`` (module doc).

    Raises ``ValueError`` on a bad shape, non-finite samples or a zero channel (as
    :func:`companion.isac.estimators.estimate_arrays`). Deterministic (no randomness).
    """
    config = _check_config(config)
    cfar = CfarConfig() if cfar is None else cfar
    if not isinstance(cfar, CfarConfig):
        raise ValueError(f"cfar must be a CfarConfig, got {type(cfar).__name__}")
    doppler_sign(convention)
    if range_alias_snr_model is not None and not isinstance(range_alias_snr_model, SnrModel):
        raise ValueError("range_alias_snr_model must be an SnrModel (snr_db(range_m)) or None")
    z = _check_channels(channels, config, batched=True)
    with _single_thread_blas():
        return _detect(z, config, cfar, convention, range_alias_snr_model)


def _parabolic(mag: np.ndarray, pi, di, ki):
    """Sub-cell offsets ``(dk, dd)`` in [-0.5, 0.5] of peaks of the magnitude map ``[P, D, K]``
    (parabola through the peak and its two neighbours; range circular, rate edges 0),
    the refined estimator's start: Newton needs a start inside the concave core."""
    n_rate, n_range = mag.shape[1], mag.shape[2]
    p0 = mag[pi, di, ki]

    def offset(lo, hi, valid):
        den = lo - 2.0 * p0 + hi
        ok = valid & (den < 0.0)
        return np.clip(np.where(ok, 0.5 * (lo - hi) / np.where(ok, den, -1.0), 0.0), -0.5, 0.5)

    dk = offset(mag[pi, di, (ki - 1) % n_range], mag[pi, di, (ki + 1) % n_range], True)
    dd = offset(mag[pi, np.maximum(di - 1, 0), ki], mag[pi, np.minimum(di + 1, n_rate - 1), ki],
                (di > 0) & (di < n_rate - 1))
    return dk, dd


def _residual(z, plan, sen, r, v, g) -> np.ndarray:
    """``z`` minus every fitted echo (``sen`` says whose channel each echo belongs to)."""
    if sen.size == 0:
        return z.copy()
    em, un = _echo(plan, r, v, g)
    onehot = np.zeros((z.shape[0], sen.size))
    onehot[sen, np.arange(sen.size)] = 1.0
    echoes = (em[:, :, None] * un[:, None, :]).reshape(sen.size, -1)
    return z - (onehot @ echoes).reshape(z.shape)


def _alias_ratio(resid, plan, ap: _AliasPlan, sen, r, v, g):
    """Doppler-lobe test (module doc step 6): ``(ratio, best, spread)`` ``[C]`` each: the
    best matched power at the detection's range over the rates outside the region
    (index ``best`` into ``ap.rates_mps``) over the power of the fitted hypothesis, and
    the 3-sigma spread of that ratio from noise, ``3 sqrt(2 / SNR_int)`` (``SNR_int``
    the detection's coherent SNR), below which the two hypotheses are not told apart."""
    n_el = plan.a_c.size * plan.b_c.size
    ur = np.exp(1j * r[:, None] * plan.a_c)                                 # [C, N]
    # range-matched own residual: resid @ ur + its own echo (N_J g exp(-j b_c v)), per sensor
    zu = plan.a_c.size * g[:, None] * np.exp(-1j * v[:, None] * plan.b_c)  # [C, M]
    sigma2 = np.empty(sen.size)
    for p in np.unique(sen):
        idx = np.nonzero(sen == p)[0]
        zu[idx] += (resid[p] @ ur[idx].T).T
        sigma2[idx] = np.mean(resid[p].real**2 + resid[p].imag**2)
    p_out = np.abs(zu @ ap.dft.T) ** 2                                     # [C, V]
    best = p_out.argmax(axis=1)
    p_in = np.abs(g * n_el) ** 2
    snr_int = np.maximum(np.abs(g) ** 2 * n_el / np.maximum(sigma2, 1e-300), 1e-12)
    spread = 3.0 * np.sqrt(2.0 / snr_int)
    return p_out[np.arange(sen.size), best] / np.maximum(p_in, 1e-300), best, spread


def _detect(z, config, cfar: CfarConfig, convention, range_model) -> DetectionBatch:
    plan = _plan(config, convention, cfar.range_oversample, cfar.rate_oversample)
    n_sensors, n_el = z.shape[0], z.shape[1] * z.shape[2]
    resid = z
    vmax = config.max_range_rate_mps
    in_region = np.abs(plan.rates_mps) < vmax + plan.rate_step_mps      # [D]
    sen = np.zeros(0, dtype=np.int64)
    r = np.zeros(0)
    v = np.zeros(0)
    g = np.zeros(0, dtype=np.complex128)
    alt = np.zeros(0)                  # in-region rate of a detection moved to its alias
    ap = _alias_plan(config, plan, convention)
    window = 10.0 ** (-cfar.same_pass_window_db / 10.0)
    passes = 0
    live = np.arange(n_sensors)         # sensors whose residual changed in the last pass
    for _ in range(cfar.max_passes):
        grid = _coarse_map(resid[live], plan)                            # [L, D, K] complex64
        power = grid.real**2 + grid.imag**2
        hit = (power > cfar_threshold(power, cfar)) & local_max(power) & in_region[None, :, None]
        count = np.bincount(sen, minlength=n_sensors)
        hit &= (count[live] < cfar.max_detections)[:, None, None]
        li, di, ki = np.nonzero(hit)
        if li.size == 0:
            break
        passes += 1
        pw = power[li, di, ki]
        dk, dd = _parabolic(np.sqrt(power), li, di, ki)
        pi = live[li]
        live = np.unique(pi)
        strongest = np.zeros(n_sensors)
        np.maximum.at(strongest, pi, pw)
        keep = pw >= window * strongest[pi]
        pi, di, ki, pw, dk, dd = (x[keep] for x in (pi, di, ki, pw, dk, dd))
        # strongest first within each sensor, capped at the remaining room
        order = np.lexsort((-pw, pi))
        pi, di, ki, dk, dd = (x[order] for x in (pi, di, ki, dk, dd))
        rank = np.arange(pi.size) - np.searchsorted(pi, pi)
        ok = rank < cfar.max_detections - count[pi]
        pi, di, ki, dk, dd = (x[ok] for x in (pi, di, ki, dk, dd))
        alt = np.concatenate([alt, np.full(pi.size, np.nan)])
        sen = np.concatenate([sen, pi])
        r = np.concatenate([r, (ki + dk) * plan.range_step_m])
        v = np.concatenate([v, plan.rates_mps[di] + dd * plan.rate_step_mps])
        g = np.concatenate([g, np.zeros(pi.size, dtype=np.complex128)])
        # joint refinement of the sensors that got new detections (the others are unchanged)
        act = np.isin(sen, pi)
        r[act], v[act], g[act] = _joint_refine(z, plan, sen[act], r[act], v[act], g[act],
                                               cfar.max_sweeps, cfar.sweep_tolerance)
        resid = _residual(z, plan, sen, r, v, g)
        # a Doppler-aliased echo is fitted at its true rate now, before its in-region
        # lobes can be taken for targets of their own in later passes
        cand = np.nonzero(act & np.isnan(alt) & (sen.size > 0))[0]
        ratio, best, spread = _alias_ratio(resid, plan, ap, sen[cand], r[cand], v[cand], g[cand])
        switch = ratio > 1.0 + spread
        better = np.zeros(sen.size, dtype=bool)
        better[cand[switch]] = True
        if np.any(better):
            best = ap.rates_mps[best[switch]]
            alt[better] = v[better]
            v[better] = best
            r[act], v[act], g[act] = _joint_refine(z, plan, sen[act], r[act], v[act], g[act],
                                                   cfar.max_sweeps, cfar.sweep_tolerance)
            resid = _residual(z, plan, sen, r, v, g)
        keep = _validated(resid, plan, sen, r, v, g, cfar.pfa)
        if not np.all(keep):
            sen, r, v, g, alt = sen[keep], r[keep], v[keep], g[keep], alt[keep]
            act = np.isin(sen, pi)
            r[act], v[act], g[act] = _joint_refine(z, plan, sen[act], r[act], v[act], g[act],
                                                   cfar.max_sweeps, cfar.sweep_tolerance)
            resid = _residual(z, plan, sen, r, v, g)
    rate_alias = np.abs(v) >= vmax
    if sen.size:
        ratio, best, spread = _alias_ratio(resid, plan, ap, sen, r, v, g)
        rate_alias |= (ratio >= 10.0 ** (-cfar.alias_margin_db / 10.0) - spread) | ~np.isnan(alt)
        fill = rate_alias & np.isnan(alt)
        alt[fill] = ap.rates_mps[best[fill]]
    # SNR from the final residual, CRLB at it
    k_per = np.bincount(sen, minlength=n_sensors)
    dof = np.maximum(n_el - 2 * k_per, 1)
    sigma2 = np.maximum(np.sum(resid.real**2 + resid.imag**2, axis=(1, 2)) / dof, 1e-300)
    s2 = sigma2[sen]
    sig = np.abs(g) ** 2 - s2 / n_el
    lo, hi = SNR_DB_LIMITS
    snr_db = np.clip(10.0 * np.log10(np.maximum(sig, 1e-12 * s2) / s2), lo, hi)
    var_r, var_v = range_rate_crlb(config, snr_db)
    r = np.mod(r, config.max_range_m)
    range_alias = np.zeros(sen.size, dtype=bool)
    if range_model is not None and sen.size:
        floor = getattr(range_model, "min_range_m", 0.0)
        range_alias = snr_db < np.asarray(range_model.snr_db(np.maximum(r, floor)))
    order = np.lexsort((-snr_db, sen))
    return DetectionBatch(sen[order], r[order], v[order], snr_db[order],
                          np.atleast_1d(var_r)[order], np.atleast_1d(var_v)[order],
                          rate_alias[order], range_alias[order], alt[order],
                          n_sensors=n_sensors, passes=passes)
