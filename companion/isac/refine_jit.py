"""Compiled joint ML refinement (issue 14, item 2: detection speed): the sweep of
:func:`companion.isac.block_fit.refine_blocks` as one numba kernel per sensor.

Same model, same sweep, same stop rule as :mod:`companion.isac.block_fit` (per sensor ``p``,
``z_p[m, n] = sum_k g_k exp(-j (a_c[n] r_k + b_c[m] v_k)) + noise``; each sweep: least-squares
gains of the sensor's echoes at the current ``(r, v)`` with the relative ridge
``RIDGE_REL trace(G) / K``, then every detection one Newton step (clipped to one grid step,
non-concave points stay) on its own residual, the other echoes of its sensor at their current
fits; a sensor stops once none of its detections moved by ``tol`` grid steps; the gains are
recomputed at the final positions). What differs is only the arithmetic order: plain loops
instead of BLAS products, so results agree with the numpy path to rounding (about 1e-12
relative), not bit for bit.

Why compiled: a sweep is 25-30 small numpy calls on ``[K, 40, 128]`` data, so the numpy path's
cost is call overhead (docs/tracking.md, speed). Here a sweep per detection is one fused pass
over the channel (``3 M_J N_J`` complex multiply-adds for the Newton sums ``data[k, i, l] =
sum_mn z b_c^i a_c^l exp(j(a_c r_k + b_c v_k))``) plus ``O(K^2 (M_J + N_J))`` for the separable
cross sums of the unit echoes. Padding slots of the numpy block layout are not computed.

JIT: ``cache=True`` (compiled once per machine into numba's cache next to this file, or
``NUMBA_CACHE_DIR``); a fresh process loads it in well under a second, a cold machine compiles
it once (a few seconds, stated in docs/tracking.md).

Arrays: ``z`` ``[M_J, N_J] complex128`` one sensor's channel; ``a_c`` ``[N_J]`` rad/m,
``b_c`` ``[M_J]`` rad/(m/s) (the plan's centred phases); ``r`` ``[K]`` m, ``v`` ``[K]`` m/s,
updated in place; returns the gains ``g`` ``[K] complex128``.
"""

from __future__ import annotations

import numpy as np
from companion.lazy_jit import njit_lazy
from companion.linalg_jit import solve_inplace

#: Relative ridge on each sensor's Gram matrix (the value of :data:`companion.isac.block_fit.RIDGE_REL`).
RIDGE_REL: float = 1e-9


@njit_lazy(cache=True)
def _phasors(x: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``exp(j x[k] coef[n])`` ``[K, L]``."""
    out = np.empty((x.size, coef.size), dtype=np.complex128)
    for k in range(x.size):
        for n in range(coef.size):
            out[k, n] = np.exp(1j * (x[k] * coef[n]))
    return out


@njit_lazy(cache=True, fastmath=True)
def _data_sums(z_re, z_im, a_c, b_c, ur, ev, full: bool) -> np.ndarray:
    """``[K, 3, 3]`` Newton sums of ``z`` (``z_re + j z_im``) at each detection (``full=False``: only
    ``[k, 0, 0]``). Real arithmetic on split parts so the inner reduction vectorises (``fastmath``:
    reassociated sums, rounding-level differences)."""
    n_m, n_n = z_re.shape
    k_n = ur.shape[0]
    out = np.zeros((k_n, 3, 3), dtype=np.complex128)
    u_re = np.empty(n_n)
    u_im = np.empty(n_n)
    for k in range(k_n):
        for n in range(n_n):
            u_re[n] = ur[k, n].real
            u_im[n] = ur[k, n].imag
        for m in range(n_m):
            w0r = 0.0
            w0i = 0.0
            w1r = 0.0
            w1i = 0.0
            w2r = 0.0
            w2i = 0.0
            if full:
                for n in range(n_n):
                    tr = z_re[m, n] * u_re[n] - z_im[m, n] * u_im[n]
                    ti = z_re[m, n] * u_im[n] + z_im[m, n] * u_re[n]
                    w0r += tr
                    w0i += ti
                    a = a_c[n]
                    w1r += tr * a
                    w1i += ti * a
                    w2r += tr * (a * a)
                    w2i += ti * (a * a)
            else:
                for n in range(n_n):
                    w0r += z_re[m, n] * u_re[n] - z_im[m, n] * u_im[n]
                    w0i += z_re[m, n] * u_im[n] + z_im[m, n] * u_re[n]
            w0 = complex(w0r, w0i)
            e0 = ev[k, m]
            e1 = e0 * b_c[m]
            e2 = e1 * b_c[m]
            out[k, 0, 0] += e0 * w0
            if full:
                w1 = complex(w1r, w1i)
                w2 = complex(w2r, w2i)
                out[k, 0, 1] += e0 * w1
                out[k, 0, 2] += e0 * w2
                out[k, 1, 0] += e1 * w0
                out[k, 1, 1] += e1 * w1
                out[k, 1, 2] += e1 * w2
                out[k, 2, 0] += e2 * w0
                out[k, 2, 1] += e2 * w1
                out[k, 2, 2] += e2 * w2
    return out


@njit_lazy(cache=True)
def _cross_sums(a_c, b_c, ur, ev):
    """``(em [K, 3, K], un [K, 3, K])``: ``em[k, i, j] = sum_m b_c^i ev_k conj(ev_j)``, ``un[k, l, j] =
    sum_n a_c^l ur_k conj(ur_j)``; the unit echo ``j``'s Newton sums at ``k`` are ``em[k, i, j] un[k, l, j]``."""
    k_n = ur.shape[0]
    em = np.zeros((k_n, 3, k_n), dtype=np.complex128)
    un = np.zeros((k_n, 3, k_n), dtype=np.complex128)
    for k in range(k_n):
        for j in range(k_n):
            s0 = 0j
            s1 = 0j
            s2 = 0j
            for m in range(b_c.size):
                t = ev[k, m] * np.conj(ev[j, m])
                s0 += t
                t1 = t * b_c[m]
                s1 += t1
                s2 += t1 * b_c[m]
            em[k, 0, j] = s0
            em[k, 1, j] = s1
            em[k, 2, j] = s2
            s0 = 0j
            s1 = 0j
            s2 = 0j
            for n in range(a_c.size):
                t = ur[k, n] * np.conj(ur[j, n])
                s0 += t
                t1 = t * a_c[n]
                s1 += t1
                s2 += t1 * a_c[n]
            un[k, 0, j] = s0
            un[k, 1, j] = s1
            un[k, 2, j] = s2
    return em, un


@njit_lazy(cache=True)
def _gains(d00, em, un, ridge_rel: float) -> np.ndarray:
    """Least-squares gains ``[K]``: ``(G + ridge I) g = d00``, ``G[k, j] = em[k, 0, j] un[k, 0, j]``."""
    k_n = d00.size
    gram = np.empty((k_n, k_n), dtype=np.complex128)
    tr = 0.0
    for k in range(k_n):
        for j in range(k_n):
            gram[k, j] = em[k, 0, j] * un[k, 0, j]
        tr += gram[k, k].real
    ridge = ridge_rel * tr / k_n
    for k in range(k_n):
        gram[k, k] += ridge
    g = d00.copy()
    solve_inplace(gram, g)      # ridge > 0: never singular
    return g


@njit_lazy(cache=True)
def refine_sensor(z_re, z_im, a_c, b_c, r, v, max_sweeps: int, tol_r: float, tol_v: float, step_r: float,
                  step_v: float, ridge_rel: float):
    """Joint refinement of one sensor's detections (module doc); ``r, v`` ``[K]`` updated in place;
    returns ``(g [K], sweeps)``: the gains at the final positions and the sweeps run. ``tol_*``: stop thresholds (m, m/s);
    ``step_*``: Newton step clip (one grid step, m, m/s)."""
    k_n = r.size
    sweeps = 0
    for _ in range(max_sweeps):
        sweeps += 1
        ur = _phasors(r, a_c)
        ev = _phasors(v, b_c)
        data = _data_sums(z_re, z_im, a_c, b_c, ur, ev, True)
        em, un = _cross_sums(a_c, b_c, ur, ev)
        d00 = np.empty(k_n, dtype=np.complex128)
        for k in range(k_n):
            d00[k] = data[k, 0, 0]
        g = _gains(d00, em, un, ridge_rel)
        done = True
        for k in range(k_n):
            own = np.empty((3, 3), dtype=np.complex128)
            for i in range(3):
                for l in range(3):
                    acc = data[k, i, l]
                    for j in range(k_n):
                        if j != k:
                            acc -= em[k, i, j] * un[k, l, j] * g[j]
                    own[i, l] = acc
            s = own[0, 0]
            s_r = 1j * own[0, 1]
            s_v = 1j * own[1, 0]
            s_rr = -own[0, 2]
            s_vv = -own[2, 0]
            s_rv = -own[1, 1]
            sc = np.conj(s)
            g_r = 2.0 * (sc * s_r).real
            g_v = 2.0 * (sc * s_v).real
            h_rr = 2.0 * (abs(s_r) ** 2 + sc * s_rr).real
            h_vv = 2.0 * (abs(s_v) ** 2 + sc * s_vv).real
            h_rv = 2.0 * (np.conj(s_r) * s_v + sc * s_rv).real
            det = h_rr * h_vv - h_rv * h_rv
            st_r = 0.0
            st_v = 0.0
            if h_rr < 0.0 and det > 0.0:
                st_r = -(h_vv * g_r - h_rv * g_v) / det
                st_v = -(-h_rv * g_r + h_rr * g_v) / det
            st_r = min(max(st_r, -step_r), step_r)
            st_v = min(max(st_v, -step_v), step_v)
            r[k] += st_r
            v[k] += st_v
            if not (abs(st_r) < tol_r and abs(st_v) < tol_v):
                done = False
        if done:
            break
    ur = _phasors(r, a_c)
    ev = _phasors(v, b_c)
    data = _data_sums(z_re, z_im, a_c, b_c, ur, ev, False)
    em, un = _cross_sums(a_c, b_c, ur, ev)
    d00 = np.empty(k_n, dtype=np.complex128)
    for k in range(k_n):
        d00[k] = data[k, 0, 0]
    return _gains(d00, em, un, ridge_rel), sweeps


def refine_compiled(z: np.ndarray, plan, sen: np.ndarray, r: np.ndarray, v: np.ndarray, max_sweeps: int,
                    tol: float):
    """:func:`companion.isac.block_fit.refine_blocks` with the compiled sweep: ``z`` ``[P, M_J, N_J]``,
    detections ``(sen, r, v)`` ``[C]``; returns new ``(r, v, g)`` ``[C]`` (the input is not changed)."""
    r_out = np.array(r, dtype=np.float64, copy=True)
    v_out = np.array(v, dtype=np.float64, copy=True)
    g_out = np.zeros(sen.size, dtype=np.complex128)
    a_c = np.ascontiguousarray(plan.a_c, dtype=np.float64)
    b_c = np.ascontiguousarray(plan.b_c, dtype=np.float64)
    tol_r, tol_v = tol * plan.range_step_m, tol * plan.rate_step_mps
    for p in np.unique(sen):
        idx = np.nonzero(sen == p)[0]
        rp, vp = r_out[idx], v_out[idx]
        zp = np.asarray(z[p], dtype=np.complex128)
        g_out[idx], _ = refine_sensor(np.ascontiguousarray(zp.real), np.ascontiguousarray(zp.imag), a_c, b_c, rp, vp, int(max_sweeps), tol_r, tol_v,
                                   float(plan.range_step_m), float(plan.rate_step_mps), RIDGE_REL)
        r_out[idx], v_out[idx] = rp, vp
    return r_out, v_out, g_out
