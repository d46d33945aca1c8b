"""Compiled Gauss-Newton of the absolute fusion model with a diagonal measurement covariance
(issue 14, item 2: association + fusion speed): :func:`companion.fusion.gauss_newton.gauss_newton`
on :class:`companion.fusion.lean_model.LeanModel` ``("absolute", W = diag(1 / sigma))`` as one
numba kernel.

Model (ENU, reference UAV first): state ``x = [s; s_dot]`` ``[6]`` (m, m/s); per UAV ``i``
``d_i = s - u_i``, ``w_i = s_dot - u_dot_i``, ``r_i = |d_i|``, ``rdot_i = d_i^T w_i / r_i``;
``h = [r; rdot]`` ``[2P]``; whitened residual ``e = W (z - h)``, ``W = diag(wgt)`` ``[2P]`` (1 / sigma);
whitened Jacobian ``W [[A, 0], [B, A]]`` with rows ``a_i = d_i / r_i``,
``b_i = (w_i - rdot_i a_i) / r_i`` (eq. 52-53). Loop (same as ``gauss_newton``): Jacobi-scaled normal
equations, trust region ``max_step_fraction`` of the range to ``anchor``, at most ``GN_HALVINGS``
halvings while the cost rises, stops on a singular or non-finite step, ``step_tol`` (relative step)
and ``sigma_tol`` (step length in linearised standard deviations; negative = off). The 6x6 solve is
Gaussian elimination with partial pivoting (LAPACK ``dgesv``'s method), so the result equals the
numpy path to rounding, not bit for bit.

Why: one fix of the absolute model is 3-6 Gauss-Newton iterations of about 15 numpy calls on
``[10, 6]`` arrays; the numpy path's cost is call overhead (docs/tracking.md, speed). ``cache=True``:
compiled once per machine (numba's cache), loaded in a fraction of a second by later processes.
"""

from __future__ import annotations

import math

import numpy as np
from companion.fusion.gauss_newton import GN_HALVINGS
from companion.lazy_jit import njit_lazy
from companion.linalg_jit import solve_inplace


@njit_lazy(cache=True)
def _residual(x, U, Ud, z, wgt, e) -> float:
    """Fills ``e`` ``[2P]`` with ``W (z - h(x))``; returns ``|e|^2``."""
    p = U.shape[0]
    c = 0.0
    for i in range(p):
        d0 = x[0] - U[i, 0]
        d1 = x[1] - U[i, 1]
        d2 = x[2] - U[i, 2]
        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        rd = (d0 * (x[3] - Ud[i, 0]) + d1 * (x[4] - Ud[i, 1]) + d2 * (x[5] - Ud[i, 2])) / r
        e[i] = wgt[i] * (z[i] - r)
        e[p + i] = wgt[p + i] * (z[p + i] - rd)
        c += e[i] * e[i] + e[p + i] * e[p + i]
    return c


@njit_lazy(cache=True)
def _jacobian(x, U, Ud, wgt, H) -> None:
    """Fills ``H`` ``[2P, 6]`` with the whitened Jacobian at ``x``."""
    p = U.shape[0]
    for i in range(p):
        d = np.empty(3)
        w = np.empty(3)
        for k in range(3):
            d[k] = x[k] - U[i, k]
            w[k] = x[3 + k] - Ud[i, k]
        r = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        a0, a1, a2 = d[0] / r, d[1] / r, d[2] / r
        wa = w[0] * a0 + w[1] * a1 + w[2] * a2
        b0, b1, b2 = (w[0] - wa * a0) / r, (w[1] - wa * a1) / r, (w[2] - wa * a2) / r
        g, q = wgt[i], wgt[p + i]
        H[i, 0], H[i, 1], H[i, 2] = g * a0, g * a1, g * a2
        H[i, 3], H[i, 4], H[i, 5] = 0.0, 0.0, 0.0
        H[p + i, 0], H[p + i, 1], H[p + i, 2] = q * b0, q * b1, q * b2
        H[p + i, 3], H[p + i, 4], H[p + i, 5] = q * a0, q * a1, q * a2


@njit_lazy(cache=True)
def gauss_newton_absolute(state, U, Ud, z, wgt, steps: int, anchor, max_step_fraction: float,
                          step_tol: float, sigma_tol: float):
    """Gauss-Newton on the whitened absolute-model cost (module doc) from ``state`` ``[6]``.
    ``U``/``Ud`` ``[P, 3]``, ``z`` ``[2P]`` (ranges then rates), ``wgt`` ``[2P]`` (1 / sigma),
    ``anchor`` ``[3]``; ``step_tol`` / ``sigma_tol`` negative = off. Returns ``(state [6], cost)``."""
    m = z.size
    x = state.copy()
    e = np.empty(m)
    en = np.empty(m)
    H = np.empty((m, 6))
    cost = _residual(x, U, Ud, z, wgt, e)
    xn = np.empty(6)
    for _ in range(steps):
        _jacobian(x, U, Ud, wgt, H)
        F = np.zeros((6, 6))
        g = np.zeros(6)
        for i in range(m):
            for k in range(6):
                g[k] += H[i, k] * e[i]
                for j in range(6):
                    F[k, j] += H[i, k] * H[i, j]
        d = np.empty(6)
        for k in range(6):
            d[k] = math.sqrt(abs(F[k, k])) + 1e-300
        A = np.empty((6, 6))
        y = np.empty(6)
        for k in range(6):
            y[k] = g[k] / d[k]
            for j in range(6):
                A[k, j] = F[k, j] / (d[k] * d[j])
        if not solve_inplace(A, y):
            break
        step = y / d
        s2 = 0.0
        for k in range(6):
            s2 += step[k] * step[k]
        if not math.isfinite(s2):
            break
        sn = math.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
        rel2 = 0.0
        for k in range(3):
            rel2 += (x[k] - anchor[k]) ** 2
        lim = max_step_fraction * math.sqrt(rel2)
        if sn > lim > 0.0:
            f = lim / sn
            for k in range(6):
                step[k] *= f
            s2 *= f * f
        t = 1.0
        accepted = False
        for _h in range(GN_HALVINGS):
            for k in range(6):
                xn[k] = x[k] + t * step[k]
            cn = _residual(xn, U, Ud, z, wgt, en)
            if math.isfinite(cn) and cn <= cost:
                x[:] = xn
                e[:] = en
                cost = cn
                accepted = True
                break
            t *= 0.5
        if not accepted:
            break
        if step_tol >= 0.0:
            xx = 0.0
            for k in range(6):
                xx += x[k] * x[k]
            if t * math.sqrt(s2) <= step_tol * (1.0 + math.sqrt(xx)):
                break
        if sigma_tol >= 0.0:
            q = 0.0
            for k in range(6):
                for j in range(6):
                    q += step[k] * F[k, j] * step[j]
            if t * math.sqrt(max(q, 0.0)) <= sigma_tol:
                break
    return x, cost
