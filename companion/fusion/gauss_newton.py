"""The one Gauss-Newton loop of the fusion (both models, the mirror refinement, the TWLS polish).

Minimises the whitened ML cost ``c(x) = |e(x)|^2`` with ``e(x) = W (z - h(x))`` (``W = L^-1``,
``L L^T`` the measurement covariance; eq. 49 for the paper's differences, its absolute counterpart
for the monostatic model) over the obstacle state ``x = [s; s_dot]`` (``[6]``, ENU m, m/s).

Step: the scaled normal equations ``(F / d d^T) y = (H^T e) / d``, ``step = y / d`` with
``H = W dh/dx`` (``[M, 6]``), ``F = H^T H`` and ``d = sqrt(|diag F|)`` (a Jacobi scaling: the
position and velocity columns differ by orders of magnitude); trust region: a position step of at
most ``max_step_fraction`` of the range from ``anchor`` (the reference UAV); step halving (4x)
while the cost rises; stop when no halving lowers the cost, when a step is not finite or
singular, or (``step_tol``) when the accepted step is at most ``step_tol (1 + |x|)``.

Unbatched, pure numpy; the model enters through two callables so that the loop is written once.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from companion.fusion import _lapack as la
from companion.fusion.obstacle import POS

#: Default trust region of :func:`gauss_newton`: position step <= this fraction of the range to the anchor.
GN_MAX_STEP_FRACTION: float = 0.1
#: Relative step below which the fusion's Gauss-Newton calls stop (the state then moves by < 1e-10 of its norm).
GN_STEP_TOL: float = 1e-10
#: Step halvings tried per iteration before the loop stops.
GN_HALVINGS: int = 4


def gauss_newton(state, residual: Callable, jacobian: Callable, steps: int, anchor, *,
                 max_step_fraction: float = GN_MAX_STEP_FRACTION, step_tol: float | None = None,
                 refresh: Callable | None = None, sigma_tol: float | None = None) -> tuple[np.ndarray, float]:
    """Gauss-Newton from ``state`` ``[6]``; returns ``(state [6], whitened cost)``.

    ``residual(x) -> e [M]`` is the whitened residual ``W (z - h(x))`` (dimensionless),
    ``jacobian(x) -> H [M, 6]`` the whitened Jacobian ``W dh/dx``; ``anchor`` ``[3]`` (m) the
    point the trust region is measured from. ``refresh(x)``: called after each accepted step when
    the whitening depends on the state (the navigation term); it must update what ``residual`` and
    ``jacobian`` use, and the cost is then re-evaluated at ``x``. ``sigma_tol``: also stop after an
    accepted step whose Mahalanobis length under the linearised covariance ``F^-1``
    (``sqrt(step^T F step)``, in standard deviations) is at most ``sigma_tol``. See the module docstring."""
    x = np.array(state, dtype=np.float64)
    e = residual(x)
    cost = float(e @ e)
    anchor = np.asarray(anchor, dtype=np.float64)
    for _ in range(steps):
        H = jacobian(x)
        Ht = H.T
        F = Ht @ H
        d = np.sqrt(np.abs(F.diagonal())) + 1e-300
        try:
            step = la.solve(F / (d[:, None] * d), (Ht @ e) / d) / d
        except np.linalg.LinAlgError:
            break
        s2 = float(step @ step)
        if not math.isfinite(s2):           # a NaN or inf component (the sum of squares carries it)
            break
        sp = step[POS]
        sn = math.sqrt(float(sp @ sp))
        rel = x[POS] - anchor
        lim = max_step_fraction * math.sqrt(float(rel @ rel))
        if sn > lim > 0.0:
            step *= lim / sn
            s2 *= (lim / sn) ** 2
        t = 1.0
        for _h in range(GN_HALVINGS):
            xn = x + t * step
            en = residual(xn)
            cn = float(en @ en)
            if math.isfinite(cn) and cn <= cost:
                x, e, cost = xn, en, cn
                break
            t *= 0.5
        else:
            break
        if step_tol is not None and t * math.sqrt(s2) <= step_tol * (1.0 + math.sqrt(float(x @ x))):
            break
        if sigma_tol is not None and t * math.sqrt(max(float(step @ F @ step), 0.0)) <= sigma_tol:
            break
        if refresh is not None:
            refresh(x)
            e = residual(x)
            cost = float(e @ e)
    return x, cost
