"""Absolute (monostatic) fusion model: every UAV's own range and range rate, not the differences.

A monostatic ISAC radar measures the absolute range ``r_i = |s - u_i|`` (m) and range rate
``rdot_i = (s - u_i)^T (s_dot - u_dot_i) / r_i`` (m/s) of the obstacle. The paper's eq. (40)-(41)
fuse the ``2P-2`` differences against the MUAV, which throws away the weighted-mean range and
rate: for a distant obstacle over a planar formation that is almost all the information
(bound a median 20x worse, docs/paper-vs-physics.md). This module fuses the ``2P`` absolute
measurements (deviation from the paper, selected by ``sensing.fusion_model = "absolute"``).

Measurement vector (ENU, reference-free): ``z = [r_1 .. r_P, rdot_1 .. rdot_P]`` (``[2P]``),
noise independent across UAVs with per-UAV variances (the sensing CRLB, eq. 38-39), plus an
optional navigation term: a sensor-position error ``e_i ~ N(0, Sigma_i)`` (``Sigma_i`` m^2,
``[P, 3, 3]`` or a scalar / ``[P]`` isotropic variance) adds ``[[a^T S a, a^T S b], [b^T S a,
b^T S b]]`` to UAV ``i``'s (range, rate) covariance, ``a_i``, ``b_i`` of eq. (52)-(53).

Estimator: a linear closed-form start (below), then Gauss-Newton on the whitened ML cost
``(z - h(o))^T C^-1 (z - h(o))`` (the absolute counterpart of eq. 49). Covariance:
``(H^T C^-1 H)^-1`` at the fix (the CRLB of :func:`companion.fusion.formation_crlb.crlb_absolute`
when there is no navigation term).

Functions are unbatched (one fusion cycle; ``P`` UAVs) unless stated.
"""

from __future__ import annotations

import numpy as np

from companion.fusion import _lapack as la
from companion.fusion.gauss_newton import GN_STEP_TOL, gauss_newton
from companion.fusion.gn_jit import gauss_newton_absolute
from companion.fusion.lean_model import LeanModel
from companion.fusion.obstacle import POS, VEL

#: Gauss-Newton iterations of :func:`absolute_wls` (stops earlier on a relative step < 1e-10).
ABSOLUTE_GN_STEPS: int = 6
#: Fewest UAVs for the absolute model (2P >= 6 unknowns).
MIN_SENSORS_ABSOLUTE: int = 3


def absolute_model(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel) -> np.ndarray:
    """Noise-free absolute measurements ``h(o) = [r_1..r_P, rdot_1..rdot_P]`` (m, m/s), ``[..., 2P]``.

    Same geometry as eq. (40)-(41) without the differencing against the reference. Batched over
    leading axes: ``obstacle_*`` ``[..., 3]``, ``sensor_*`` ``[..., P, 3]`` (ENU)."""
    d = np.asarray(obstacle_pos)[..., None, :] - sensor_pos
    w = np.asarray(obstacle_vel)[..., None, :] - sensor_vel
    r = np.sqrt(np.einsum("...k,...k->...", d, d))
    rd = np.einsum("...k,...k->...", d, w) / r
    return np.concatenate([r, rd], axis=-1)


def absolute_jacobian(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel) -> np.ndarray:
    """``d h / d [s; s_dot]`` = ``[[A, 0], [B, A]]`` with rows ``a_i^T``, ``b_i^T`` of eq. (52)-(53)
    (not differenced), ``[..., 2P, 6]``: ``a_i = (s-u_i)/r_i`` (1), ``b_i = (s_dot-u_dot_i)/r_i -
    rdot_i (s-u_i)/r_i^2`` (1/s)."""
    a, b = _ab(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
    p = a.shape[-2]
    H = np.zeros(a.shape[:-2] + (2 * p, 6))
    H[..., :p, POS] = a
    H[..., p:, POS] = b
    H[..., p:, VEL] = a
    return H


def _ab(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel):
    d = np.asarray(obstacle_pos)[..., None, :] - sensor_pos
    w = np.asarray(obstacle_vel)[..., None, :] - sensor_vel
    r = np.sqrt(np.einsum("...k,...k->...", d, d))[..., None]
    a = d / r
    b = w / r - np.einsum("...k,...k->...", d, w)[..., None] * d / r**3
    return a, b


def sensor_cov_array(sensor_pos_cov, p: int) -> np.ndarray | None:
    """Normalise a sensor-position covariance to ``[P, 3, 3]`` (m^2) or ``None`` (no navigation term).

    Accepts ``None``, a scalar variance (m^2, isotropic, every UAV), ``[P]`` isotropic variances or
    ``[P, 3, 3]`` symmetric PSD matrices. Raises ``ValueError`` on a wrong shape, NaN/inf, a negative
    variance or a non-PSD matrix."""
    if sensor_pos_cov is None:
        return None
    s = np.asarray(sensor_pos_cov, dtype=np.float64)
    if not np.isfinite(s).all():
        raise ValueError("sensor_pos_cov contains NaN or inf")
    if s.ndim == 0 or s.shape == (p,):
        if np.any(s < 0.0):
            raise ValueError("sensor_pos_cov: variances must be >= 0")
        s = np.broadcast_to(s, (p,))[:, None, None] * np.eye(3)
    elif s.shape != (p, 3, 3):
        raise ValueError(f"sensor_pos_cov must be a scalar, shape ({p},) or ({p}, 3, 3), got {s.shape}")
    if not np.allclose(s, np.swapaxes(s, -1, -2), atol=1e-12, rtol=1e-9):
        raise ValueError("sensor_pos_cov matrices must be symmetric")
    if np.any(np.linalg.eigvalsh(s)[:, 0] < -1e-12):
        raise ValueError("sensor_pos_cov matrices must be positive semi-definite")
    if not np.any(s):
        return None
    return s


def absolute_covariance(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2,
                        sensor_pos_cov=None) -> np.ndarray:
    """Covariance ``C`` ``[2P, 2P]`` of the absolute measurements: ``diag(range_var, rate_var)`` plus the
    navigation term ``J_u Sigma J_u^T`` (``J_u`` = d h / d u_i = ``-[a_i; b_i]`` per UAV, evaluated at the
    given obstacle state). ``sensor_pos_cov`` ``[P, 3, 3]`` or ``None`` (see :func:`sensor_cov_array`)."""
    rv = np.asarray(range_var_m2, dtype=np.float64)
    vv = np.asarray(rate_var_m2ps2, dtype=np.float64)
    p = rv.shape[-1]
    C = np.diag(np.concatenate([rv, vv]))
    if sensor_pos_cov is not None:
        a, b = _ab(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
        Sa = np.einsum("pij,pj->pi", sensor_pos_cov, a)
        Sb = np.einsum("pij,pj->pi", sensor_pos_cov, b)
        idx = np.arange(p)
        C[idx, idx] += np.einsum("pi,pi->p", a, Sa)
        C[p + idx, p + idx] += np.einsum("pi,pi->p", b, Sb)
        ab = np.einsum("pi,pi->p", a, Sb)
        C[idx, p + idx] += ab
        C[p + idx, idx] += ab
    return C


def difference_matrix(p: int) -> np.ndarray:
    """``T`` ``[2P-2, 2P]``: eq. (40)-(41) as a linear map of the absolute measurements
    (``r_i - r_1``, ``rdot_i - rdot_1``, ``i = 2..P``; reference = index 0)."""
    t = np.zeros((p - 1, p))
    t[:, 0] = -1.0
    t[np.arange(p - 1), np.arange(1, p)] = 1.0
    T = np.zeros((2 * p - 2, 2 * p))
    T[:p - 1, :p] = t
    T[p - 1:, p:] = t
    return T


def information(H: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Fisher information ``H^T C^-1 H`` ``[6, 6]`` of a linearised Gaussian model (eq. 50 form)."""
    Hw = whitening(C) @ H
    return Hw.T @ Hw


def inverse_or_inf(F: np.ndarray, max_condition: float = 1e15) -> tuple[np.ndarray, float]:
    """``(F^-1, scaled condition number)``; an ``inf`` diagonal when ``F`` is singular or worse
    conditioned than ``max_condition`` (never finite garbage)."""
    if not np.isfinite(F).all() or np.any(np.diag(F) <= 0.0):
        return np.where(np.eye(6, dtype=bool), np.inf, 0.0), float("inf")
    d = np.sqrt(np.diag(F))
    Fs = F / (d[:, None] * d)
    ev = la.eigvalsh(Fs)
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    if not np.isfinite(cond) or cond > max_condition:
        return np.where(np.eye(6, dtype=bool), np.inf, 0.0), cond
    return la.inv(Fs) / (d[:, None] * d), cond


def whitening(C) -> np.ndarray:
    """``W = L^-1`` with ``C = L L^T`` (Cholesky), so that ``|W e|^2 = e^T C^-1 e``; ``[M, M]``."""
    C = np.asarray(C, dtype=np.float64)
    if not np.any(C - np.diag(np.diag(C))):
        return np.diag(1.0 / np.sqrt(np.diag(C)))
    return la.inv(la.cholesky(C))


def absolute_cost(state, sensor_pos, sensor_vel, z, whiten) -> float:
    """Whitened ML cost ``|W (z - h(o))|^2`` (dimensionless; chi-square with ``2P-6`` dof at the
    ML fix), ``W`` of :func:`whitening`."""
    w = whiten @ (z - absolute_model(state[POS], state[VEL], sensor_pos, sensor_vel))
    return float(w @ w)


def absolute_start(sensor_pos, sensor_vel, ranges_m, rates_mps, range_var_m2, rate_var_m2ps2, frame,
                   side: float = 1.0, prior_normal_m: float | None = None) -> np.ndarray:
    """Closed-form start ``[s; s_dot]`` from absolute ranges/rates (linear in the squares).

    Frame ``frame`` ``[3, 3]`` (rows = axes, third = the best-fit sensor-plane normal), origin the
    reference UAV ``u_1``; ``p = R (s - u_1)``, ``x_i = R (u_i - u_1)``. Position:
    ``r_i^2 - |x_i|^2 = rho - 2 x_i^T p`` with ``rho = |p|^2``: weighted LS for the in-plane
    ``[p_a, p_b, rho]`` (``x_in p_n`` taken as known from ``prior_normal_m``, 0 without), then
    ``p_n = side sqrt(rho - p_a^2 - p_b^2)`` (mirror side ``side`` = +-1 along the normal). Velocity:
    ``(s - u_i)^T (s_dot - u_dot_i) = r_i rdot_i`` is linear in ``s_dot`` given ``s``: weighted LS
    (weights ``1 / (r_i^2 var_rate_i)``). Rough start only: :func:`absolute_wls` refines it."""
    U = np.asarray(sensor_pos, dtype=np.float64)
    Ud = np.asarray(sensor_vel, dtype=np.float64)
    R = np.asarray(frame, dtype=np.float64)
    r = np.asarray(ranges_m, dtype=np.float64)
    x = (U - U[0]) @ R.T
    pn = 0.0 if prior_normal_m is None else float(prior_normal_m)
    G = np.column_stack([-2.0 * x[:, 0], -2.0 * x[:, 1], np.ones(len(r))])
    h = r * r - (x * x).sum(1) + 2.0 * x[:, 2] * pn
    wgt = 1.0 / np.sqrt(4.0 * r * r * np.asarray(range_var_m2))
    sol = scaled_lstsq(G * wgt[:, None], h * wgt)
    pa, pb, rho = sol
    pn = side * np.sqrt(max(rho - pa * pa - pb * pb, 0.0))
    s = U[0] + R.T @ np.array([pa, pb, pn])
    d = s - U
    rhs = r * np.asarray(rates_mps) + (d * Ud).sum(1)
    wv = 1.0 / np.sqrt(r * r * np.asarray(rate_var_m2ps2))
    sdot = scaled_lstsq(d * wv[:, None], rhs * wv)
    return np.concatenate([s, sdot])


def scaled_lstsq(A, b) -> np.ndarray:
    """Least squares ``argmin |A x - b|`` (``A`` ``[M, N]`` full column rank, ``N`` <= 4) by the
    column-scaled normal equations (one small LAPACK solve; the closed-form starts are well
    conditioned after the scaling). NaN when singular (a start, refined by Gauss-Newton, or replaced)."""
    d = np.sqrt((A * A).sum(0)) + 1e-300
    As = A / d
    try:
        return la.solve(As.T @ As, As.T @ b) / d
    except np.linalg.LinAlgError:
        return np.full(A.shape[1], np.nan)


def absolute_wls(sensor_pos, sensor_vel, ranges_m, rates_mps, range_var_m2, rate_var_m2ps2, initial_state,
                 sensor_pos_cov=None, *, steps: int = ABSOLUTE_GN_STEPS, max_step_fraction: float = 0.1):
    """Gauss-Newton ML fix on the absolute measurements (whitened cost of :func:`absolute_cost`).

    Inputs unbatched, not validated (``fuse_reports`` validates): ``sensor_*`` ``[P, 3]`` (ENU m, m/s),
    ``ranges_m``/``rates_mps``/variances ``[P]``, ``initial_state`` ``[6]``, ``sensor_pos_cov``
    ``[P, 3, 3]`` or ``None``. Trust region: a position step of at most ``max_step_fraction`` of the
    range to ``u_1``; step halving (4x) when the cost rises. The navigation term of ``C`` is
    re-evaluated at each iterate. Returns ``(state [6], cost, covariance C [2P, 2P] at the fix)``."""
    x, cost, C, _ = absolute_wls_lean(sensor_pos, sensor_vel, ranges_m, rates_mps, range_var_m2, rate_var_m2ps2,
                                      initial_state, sensor_pos_cov, steps=steps, max_step_fraction=max_step_fraction)
    return x, cost, C


def absolute_wls_lean(sensor_pos, sensor_vel, ranges_m, rates_mps, range_var_m2, rate_var_m2ps2, initial_state,
                      sensor_pos_cov=None, *, steps: int = ABSOLUTE_GN_STEPS, max_step_fraction: float = 0.1,
                      sigma_tol: float | None = None):
    """:func:`absolute_wls` that also returns the cycle's :class:`companion.fusion.lean_model.LeanModel`
    (whitening at the fix): ``(state, cost, C, lean)``. ``sigma_tol``: also stop after an accepted
    step of at most that many standard deviations (:func:`companion.fusion.gauss_newton.gauss_newton`)."""
    U, Ud = sensor_pos, sensor_vel
    z = np.concatenate([ranges_m, rates_mps])
    x0 = np.array(initial_state, dtype=np.float64)
    if sensor_pos_cov is None:        # C diagonal and state-independent: W = C^-1/2 directly
        var = np.concatenate([np.asarray(range_var_m2, dtype=np.float64),
                              np.asarray(rate_var_m2ps2, dtype=np.float64)])
        wgt = 1.0 / np.sqrt(var)
        lm = LeanModel("absolute", U, Ud, z, np.diag(wgt))
        # the compiled loop of gauss_newton on this model (companion.fusion.gn_jit: equal to rounding)
        x, cost = gauss_newton_absolute(x0, np.ascontiguousarray(U, dtype=np.float64),
                                        np.ascontiguousarray(Ud, dtype=np.float64), np.asarray(z, dtype=np.float64),
                                        wgt, int(steps), np.asarray(U[0], dtype=np.float64),
                                        float(max_step_fraction), GN_STEP_TOL,
                                        -1.0 if sigma_tol is None else float(sigma_tol))
        return x, float(cost), np.diag(var), lm
    cur = {}

    def set_whitening(y):
        cur["C"] = absolute_covariance(y[POS], y[VEL], U, Ud, range_var_m2, rate_var_m2ps2, sensor_pos_cov)
        cur["lm"] = LeanModel("absolute", U, Ud, z, whitening(cur["C"]))

    set_whitening(x0)
    x, cost = gauss_newton(x0, lambda y: cur["lm"].residual(y), lambda y: cur["lm"].jacobian(y), steps, U[0],
                           max_step_fraction=max_step_fraction, step_tol=GN_STEP_TOL, refresh=set_whitening,
                           sigma_tol=sigma_tol)
    return x, cost, cur["C"], cur["lm"]


def absolute_fix_covariance(state, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2,
                            sensor_pos_cov=None) -> tuple[np.ndarray, float]:
    """``((H^T C^-1 H)^-1 [6, 6], scaled FIM condition)`` at ``state``: the absolute-model CRLB
    (equal to :func:`companion.fusion.formation_crlb.crlb_absolute` without the navigation term);
    ``inf`` diagonal when singular."""
    H = absolute_jacobian(state[POS], state[VEL], sensor_pos, sensor_vel)
    C = absolute_covariance(state[POS], state[VEL], sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2,
                            sensor_pos_cov)
    return inverse_or_inf(information(H, C))


def difference_fix_covariance(state, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2,
                              sensor_pos_cov) -> tuple[np.ndarray, float]:
    """Eq. (48)-(55) CRLB of the difference model with a navigation term: ``D = T H``,
    ``Q = T C T^T`` (``T`` of :func:`difference_matrix`, ``C`` of :func:`absolute_covariance`);
    without the navigation term ``Q`` is eq. (54)-(55). ``[6, 6]`` and the scaled condition."""
    p = np.shape(sensor_pos)[0]
    T = difference_matrix(p)
    H = T @ absolute_jacobian(state[POS], state[VEL], sensor_pos, sensor_vel)
    C = absolute_covariance(state[POS], state[VEL], sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2,
                            sensor_pos_cov)
    return inverse_or_inf(information(H, T @ C @ T.T))


def effective_variances(state, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2, sensor_pos_cov):
    """Per-UAV ``(range var, rate var)`` ``[P]`` with the diagonal of the navigation term added (the
    difference-model TWLS takes per-UAV variances only; the range/rate cross term is neglected there
    and kept in the reported covariance)."""
    rv = np.asarray(range_var_m2, dtype=np.float64)
    vv = np.asarray(rate_var_m2ps2, dtype=np.float64)
    if sensor_pos_cov is None:
        return rv, vv
    a, b = _ab(state[POS], state[VEL], sensor_pos, sensor_vel)
    return (rv + np.einsum("pi,pij,pj->p", a, sensor_pos_cov, a),
            vv + np.einsum("pi,pij,pj->p", b, sensor_pos_cov, b))
