"""Multi-echo ML fitting on DM-RS channel matrices: the numerical core shared by the
fast detector (:mod:`companion.isac.detection`) and its reference loop
(:mod:`companion.isac.detection_reference`), issue 14 item 2.

Model per sensor ``p`` (eq. 26, centred phases of :func:`companion.isac.estimators._plan`)::

    z_p[m, n] = sum_k g_k exp(-j (a_c[n] r_k + b_c[m] v_k)) + noise,   k in detections of p

``r`` range (m), ``v`` range rate (m/s), ``g`` complex gain; arrays ``[C]`` over the
detections of a batch, ``sen`` ``[C] int`` the sensor row of each.

Phasors ``exp(j x coef)`` (``coef`` = ``a_c`` ``[N_J]`` or ``b_c`` ``[M_J]``) are computed
from two short tables instead of one complex exponential per element: both axes are
integer multiples of one step (subcarrier comb of 2; DM-RS symbol indices), so
``coef[i] = c0 + step * (B h_i + l_i)`` and ``exp(j x coef[i]) = lo[l_i] hi[h_i]`` with
``lo = exp(j x (c0 + step l))``, ``hi = exp(j x step B h)`` (same values to rounding,
about 5x fewer transcendental calls, which dominate on this CPU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.constants import SPEED_OF_LIGHT_MPS
from companion.isac.crlb import range_rate_crlb
from companion.isac.detection_records import DetectionBatch
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import _newton_step
from companion.isac.snr import SNR_DB_LIMITS

#: Low-table length of the factorised phasors (module doc).
_PHASOR_BASE: int = 16


# --------------------------------------------------------------------------- phasors
@dataclass(frozen=True)
class _Phasor:
    """``exp(j x coef)`` tables for one coefficient vector (module doc)."""

    lo: np.ndarray          # [B] c0 + step * l
    hi: np.ndarray          # [H] step * B * h
    i_lo: np.ndarray        # [L] int
    i_hi: np.ndarray        # [L] int
    coef: np.ndarray        # [L] (fallback when not integer-spaced)
    factored: bool


def _make_phasor(coef: np.ndarray) -> _Phasor:
    """Tables of :func:`cis` for ``coef``: the step is the smallest gap divided by the least
    ``q <= 16`` that makes every offset an integer (the DM-RS symbol gaps 3 and 5: ``q = 3``)."""
    d = np.diff(coef)
    dmin = float(np.min(np.abs(d))) if d.size else 0.0
    tol = 1e-12 * float(np.max(np.abs(coef))) if coef.size else 0.0
    for q in range(1, 17):
        step = dmin / q
        if step <= 0.0:
            break
        idx = np.rint((coef - coef[0]) / step)
        if np.all(idx >= 0) and np.allclose(coef[0] + step * idx, coef, rtol=0.0, atol=tol):
            break
    else:
        step = 0.0
    if step <= 0.0:
        idx = np.zeros(coef.size, dtype=np.int64)
        return _Phasor(coef, coef, idx, idx, coef, False)
    step = float(np.dot(idx, coef - coef[0]) / np.dot(idx, idx))      # least squares over the span
    idx = idx.astype(np.int64)
    b = _PHASOR_BASE
    return _Phasor(coef[0] + step * np.arange(b), step * b * np.arange(idx.max() // b + 1),
                   idx % b, idx // b, coef, True)


_PHASORS: dict[int, tuple] = {}


def _phasors(plan) -> tuple[_Phasor, _Phasor]:
    """``(range, rate)`` phasor tables of ``plan`` (cached; the plan is kept alive with them)."""
    hit = _PHASORS.get(id(plan))
    if hit is None or hit[0] is not plan:
        hit = (plan, _make_phasor(plan.a_c), _make_phasor(plan.b_c))
        _PHASORS[id(plan)] = hit
    return hit[1], hit[2]


def cis(x: np.ndarray, ph: _Phasor) -> np.ndarray:
    """``exp(j x[:, None] coef[None, :])`` ``[C, L]`` complex (module doc)."""
    x = np.asarray(x, dtype=np.float64)
    if not ph.factored:
        return np.exp(1j * x[:, None] * ph.coef)
    lo = np.exp(1j * x[:, None] * ph.lo)
    hi = np.exp(1j * x[:, None] * ph.hi)
    return lo[:, ph.i_lo] * hi[:, ph.i_hi]


# --------------------------------------------------------------------------- fitting
def _echo(plan, r, v, g) -> tuple[np.ndarray, np.ndarray]:
    """Fitted echo ``g exp(-j(a_c r + b_c v))``: rate and range factors ``[C, M]``, ``[C, N]``."""
    pa, pb = _phasors(plan)
    return g[:, None] * np.conj(cis(v, pb)), np.conj(cis(r, pa))


def _sums(z: np.ndarray, plan, sen: np.ndarray, r, v):
    """Newton sums of every detection without forming per-detection residual copies.

    Returns ``(data, cross, same)``: ``data[k, i, l] = sum_mn z[sen_k] b_c^i a_c^l
    exp(j(a_c r_k + b_c v_k))`` ``[C, 3, 3]``, ``cross[k, i, l, j]`` the same sums of
    the unit echo ``exp(-j(a_c r_j + b_c v_j))`` ``[C, 3, 3, C]`` (separable: rank-1
    echoes), and ``same`` ``[C, C]`` (same sensor). The sums of detection ``k``'s own
    residual are ``data - sum_{j != k, same} g_j cross[..., j]``.
    """
    c = sen.size
    pa, pb = _phasors(plan)
    ur = cis(r, pa)                                                         # [C, N]
    ev = cis(v, pb)                                                         # [C, M]
    u = ur[:, :, None] * plan.a_pow                                         # [C, N, 3]
    e = ev[:, :, None] * plan.b_pow                                         # [C, M, 3]
    data = np.empty((c, 3, 3), dtype=np.complex128)
    for p in np.unique(sen):                                                # one matmul per sensor
        idx = np.nonzero(sen == p)[0]
        zu = z[p] @ u[idx].transpose(1, 0, 2).reshape(u.shape[1], -1)      # [M, 3 C_p]
        zu = zu.reshape(zu.shape[0], idx.size, 3).transpose(1, 0, 2)        # [C_p, M, 3]
        data[idx] = e[idx].transpose(0, 2, 1) @ zu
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
    """Joint ML refinement of all detections (:mod:`companion.isac.detection` step 4).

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


def _joint_refine_each(z, plan, sen, r, v, g, max_sweeps: int, tol: float):
    """:func:`_joint_refine` with a convergence test per sensor: a sensor whose detections all
    moved by less than ``tol`` grid steps leaves the sweeps (its echoes do not couple to other
    sensors', so this is each sensor's own refinement, batched); an unresolved cluster that keeps
    moving no longer holds every other sensor for ``max_sweeps``. Returns ``(r, v, g)``."""
    if sen.size == 0:
        return r, v, g
    r, v = r.copy(), v.copy()
    g = np.zeros(sen.size, dtype=np.complex128)
    live = np.ones(sen.size, dtype=bool)
    for _ in range(max_sweeps):
        k = np.nonzero(live)[0]
        sk = sen[k]
        data, cross, same = _sums(z, plan, sk, r[k], v[k])
        gk = _gains(data, cross, same)
        g[k] = gk
        r2, v2 = _newton_step(_own_sums(data, cross, same, gk), plan, r[k], v[k])
        moved = np.maximum(np.abs(r2 - r[k]) / plan.range_step_m, np.abs(v2 - v[k]) / plan.rate_step_mps)
        r[k], v[k] = r2, v2
        worst = np.zeros(int(sen.max()) + 1)
        np.maximum.at(worst, sk, moved)
        live[k] = worst[sk] >= tol
        if not live.any():
            break
    data, cross, same = _sums(z, plan, sen, r, v)      # gains of all at the final positions
    return r, v, _gains(data, cross, same)


def _parabolic(mag: np.ndarray, pi, di, ki, squared: bool = False):
    """Sub-cell offsets ``(dk, dd)`` in [-0.5, 0.5] of peaks of the magnitude map ``[P, D, K]``
    (parabola through the peak and its two neighbours; range circular, rate edges 0),
    the refined estimator's start: Newton needs a start inside the concave core. ``squared``:
    ``mag`` is the power map (the magnitude is taken at the five cells used only)."""
    n_rate, n_range = mag.shape[1], mag.shape[2]

    def at(d, k):
        x = mag[pi, d, k]
        return np.sqrt(x) if squared else x

    p0 = at(di, ki)

    def offset(lo, hi, valid):
        den = lo - 2.0 * p0 + hi
        ok = valid & (den < 0.0)
        return np.clip(np.where(ok, 0.5 * (lo - hi) / np.where(ok, den, -1.0), 0.0), -0.5, 0.5)

    dk = offset(at(di, (ki - 1) % n_range), at(di, (ki + 1) % n_range), True)
    dd = offset(at(np.maximum(di - 1, 0), ki), at(np.minimum(di + 1, n_rate - 1), ki),
                (di > 0) & (di < n_rate - 1))
    return dk, dd


def _residual(z, plan, sen, r, v, g) -> np.ndarray:
    """``z`` minus every fitted echo (``sen`` says whose channel each echo belongs to)."""
    out = z.copy()
    if sen.size == 0:
        return out
    em, un = _echo(plan, r, v, g)
    for p in np.unique(sen):
        idx = np.nonzero(sen == p)[0]
        out[p] -= em[idx].T @ un[idx]
    return out


# --------------------------------------------------------------------------- alias test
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


def _alias_ratio(resid, plan, ap: _AliasPlan, sen, r, v, g):
    """Doppler-lobe test (detection step 6): ``(ratio, best, spread)`` ``[C]`` each: the
    best matched power at the detection's range over the rates outside the region
    (index ``best`` into ``ap.rates_mps``) over the power of the fitted hypothesis, and
    the 3-sigma spread of that ratio from noise, ``3 sqrt(2 / SNR_int)`` (``SNR_int``
    the detection's coherent SNR), below which the two hypotheses are not told apart."""
    n_el = plan.a_c.size * plan.b_c.size
    pa, pb = _phasors(plan)
    ur = cis(r, pa)                                                         # [C, N]
    # range-matched own residual: resid @ ur + its own echo (N_J g exp(-j b_c v)), per sensor
    zu = plan.a_c.size * g[:, None] * np.conj(cis(v, pb))                  # [C, M]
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


# --------------------------------------------------------------------------- output
def _finish(resid, config, plan, ap, cfar, range_model, n_sensors, passes, sen, r, v, g, alt) -> DetectionBatch:
    """Alias flags, SNR from the final residual, CRLB variances, sorted batch (detection steps 5-6)."""
    n_el = resid.shape[1] * resid.shape[2]
    vmax = config.max_range_rate_mps
    rate_alias = np.abs(v) >= vmax
    if sen.size:
        ratio, best, spread = _alias_ratio(resid, plan, ap, sen, r, v, g)
        rate_alias |= (ratio >= 10.0 ** (-cfar.alias_margin_db / 10.0) - spread) | ~np.isnan(alt)
        fill = rate_alias & np.isnan(alt)
        alt[fill] = ap.rates_mps[best[fill]]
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
