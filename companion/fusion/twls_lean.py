"""Lean single-problem TWLS (the same algorithm and modes as :func:`companion.fusion.twls.twls_arrays`,
fewer numpy calls: the per-cycle latency path of :func:`companion.fusion.fuse.fuse_reports`) and the
one-problem CRLB. Eq. (40)-(47); see :mod:`companion.fusion.twls` for the modes."""

from __future__ import annotations

import numpy as np

from companion.fusion import _lapack as la
from companion.fusion import formation_crlb as fc
from companion.fusion.gauss_newton import GN_STEP_TOL, gauss_newton
from companion.fusion.lean_model import LeanModel
from companion.fusion.obstacle import POS, VEL
from companion.fusion.twls_common import (COPLANAR_TOL_M, COPLANAR_TOL_MPS, DUAL_TOL, ILL_CONDITIONED_GN_STEPS,
                                          INCONSISTENT_COST, NEAR_PLANAR_GN_STEPS, PLANAR_TOL, REFINE_CONDITION)


# ----------------------------------------------------------------------------------------
# lean single-problem TWLS (same algorithm as twls_arrays, fewer numpy calls: per-cycle latency)
# ----------------------------------------------------------------------------------------
def _q_dense(var):
    m = var.size - 1
    q = np.full((m, m), var[0])
    q.flat[::m + 1] += var[1:]
    return q


def _wls1(G, C, h):
    """``(G^T C^-1 G)^-1 G^T C^-1 h`` for one problem via one solve with ``C``; returns phi, Ns
    (the unit-diagonal scaled normal matrix) and N (unscaled)."""
    Z = la.solve(C, np.column_stack([G, h]))
    Gt = G.T
    N = Gt @ Z[:, :-1]
    d = np.sqrt(np.abs(np.diag(N))) + 1e-300
    Ns = N / (d[:, None] * d)
    phi = la.solve(Ns, (Gt @ Z[:, -1]) / d) / d
    return phi, Ns, N


def _c1(r_i, rd_i, Q):
    """``B1 Q B1^T`` with ``B1 = [[B, 0], [B_dot, B]]`` (diagonal blocks, elementwise)."""
    m = r_i.size
    b = 2.0 * r_i
    bd = 2.0 * rd_i
    Qr, Qv = Q[:m, :m], Q[m:, m:]
    C = np.empty((2 * m, 2 * m))
    C[:m, :m] = np.outer(b, b) * Qr
    C[:m, m:] = np.outer(b, bd) * Qr
    C[m:, :m] = C[:m, m:].T
    C[m:, m:] = np.outer(bd, bd) * Qr + np.outer(b, b) * Qv
    return C


#: Stage-2 design matrix of eq. (47) (``phi2 = [p (.) p; p (.) q]`` from ``[p; r_1; q; rdot_1]``).
_G2 = np.zeros((8, 6))
_G2[0:3, 0:3] = np.eye(3)
_G2[3, 0:3] = 1.0
_G2[4:7, 3:6] = np.eye(3)
_G2[7, 3:6] = 1.0


def _lean_core(U, Ud, rd, rr, range_var, rate_var, prior_position, R, planar: bool, n_reweight: int,
               pre: tuple | None = None):
    """One TWLS solve in one mode (no Gauss-Newton): ``(p_loc, q_loc, cond1, clamped, ambiguous,
    exact, R, Q, pre)`` in the plane frame ``R`` (adjusted to a proper, upward rotation); ``pre`` =
    ``(R, x, v, Q, h0)``, the mode-independent terms, passed back in to solve the other mode."""
    if pre is None:
        R = R.copy()
        if R[2, 2] < 0:
            R[2] = -R[2]
        if np.linalg.det(R) < 0:
            R[1] = -R[1]
        x = (U[1:] - U[0]) @ R.T
        v = (Ud[1:] - Ud[0]) @ R.T
        m = rd.size
        Q = np.zeros((2 * m, 2 * m))
        Q[:m, :m] = _q_dense(range_var)
        Q[m:, m:] = _q_dense(rate_var)
        h0 = np.concatenate([rd * rd - (x * x).sum(1), 2.0 * (rd * rr - (v * x).sum(1))])
        pre = (R, x, v, Q, h0)
    R, x, v, Q, h0 = pre
    m = rd.size
    clamped = False
    ambiguous = False
    exact = False
    if planar:
        G = np.zeros((2 * m, 6))
        G[:m, 0:2] = x[:, :2]
        G[:m, 2] = rd
        G[m:, 0:2] = v[:, :2]
        G[m:, 2] = rr
        G[m:, 3:5] = x[:, :2]
        G[m:, 5] = rd
        G *= -2.0
        xn, vn = x[:, 2], v[:, 2]
        if prior_position is None or not np.isfinite(prior_position).all():
            sgn, ambiguous = 1.0, True
        else:
            sgn = 1.0 if float(R[2] @ (prior_position - U[0])) >= 0.0 else -1.0
        pn = float(R[2] @ (prior_position - U[0])) if not ambiguous else 0.0
        qn = 0.0
        C = Q
        exact = bool(np.abs(xn).max() <= COPLANAR_TOL_M and np.abs(vn).max() <= COPLANAR_TOL_MPS)
        n_iter = n_reweight + 1
        for it in range(n_iter):
            h = h0 if exact else h0 + np.concatenate([2.0 * xn * pn, 2.0 * (vn * pn + xn * qn)])
            phi, Ns, _ = _wls1(G, C, h)
            pa, pb, r1, qa, qb, rd1 = phi.tolist()
            rad = r1 * r1 - pa * pa - pb * pb
            clamped = rad < 0.0
            pn = sgn * np.sqrt(max(rad, 0.0))
            qn = (r1 * rd1 - pa * qa - pb * qb) / pn if abs(pn) > 1e-9 * max(abs(r1), 1.0) else 0.0
            if it < n_iter - 1:
                C = _c1(rd + r1, rr + rd1, Q)
        p_loc = np.array([pa, pb, pn])
        q_loc = np.array([qa, qb, qn])
    else:
        G = np.zeros((2 * m, 8))
        G[:m, 0:3] = x
        G[:m, 3] = rd
        G[m:, 0:3] = v
        G[m:, 3] = rr
        G[m:, 4:7] = x
        G[m:, 7] = rd
        G *= -2.0
        C = Q
        for it in range(n_reweight + 1):
            phi, Ns, N = _wls1(G, C, h0)
            if it < n_reweight:
                C = _c1(rd + phi[3], rr + phi[7], Q)
        cov1 = la.inv(N)          # (G^T C^-1 G)^-1 of the last stage-1 solve
        p1 = phi[0:3]
        a = p1 / np.linalg.norm(p1)
        wv = a - 1.0 / np.sqrt(3.0)
        wn = float(wv @ wv)
        H = np.eye(3) - 2.0 * np.outer(wv, wv) / wn if wn > 1e-20 else np.eye(3)
        T = np.zeros((8, 8))
        T[0:3, 0:3] = H
        T[4:7, 4:7] = H
        T[3, 3] = T[7, 7] = 1.0
        ph = T @ phi
        cv = T @ cov1 @ T.T
        pr_ = np.append(ph[0:3], ph[3])
        qr_ = np.append(ph[4:7], ph[7])
        h2 = np.concatenate([pr_ * pr_, pr_ * qr_])
        B2 = np.zeros((8, 8))
        i4 = np.arange(4)
        B2[i4, i4] = 2.0 * pr_
        B2[4 + i4, i4] = qr_
        B2[4 + i4, 4 + i4] = pr_
        phi2, _, _ = _wls1(_G2, B2 @ cv @ B2.T, h2)
        sg = np.where(ph[0:3] >= 0.0, 1.0, -1.0)
        pf = sg * np.sqrt(np.abs(phi2[0:3]))
        qf = phi2[3:6] / np.where(np.abs(pf) > 0, pf, 1.0)
        p_loc = H @ pf
        q_loc = H @ qf
    ev = la.eigvalsh(Ns)
    cond1 = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    exact_out = bool(planar and exact)
    return p_loc, q_loc, cond1, bool(clamped), bool(ambiguous), exact_out, R, Q, pre


def _gn_lean(pos, vel, U, Ud, rd, rr, W, steps: int, lean: LeanModel | None = None):
    """Unbatched :func:`gauss_newton_polish` (same steps: scaled normal equations, trust region
    ``GN_MAX_STEP_FRACTION``, 4 halvings) with the whitening ``W = L^-1`` of eq. (54)-(55) ``Q``
    (``lean``: the cycle's :class:`LeanModel`, built from ``W`` when ``None``); stops early once a
    step is below ``GN_STEP_TOL`` of the state."""
    lm = lean if lean is not None else LeanModel("difference", U, Ud, np.concatenate([rd, rr]), W)
    x, _ = gauss_newton(np.concatenate([pos, vel]), lm.residual, lm.jacobian, steps, U[0], step_tol=GN_STEP_TOL)
    return x[POS], x[VEL]


def _lean_cost(pos, vel, U, Ud, rd, rr, W, lean: LeanModel | None = None) -> float:
    if lean is not None:
        return lean.cost(np.concatenate([pos, vel]))
    w = W @ (np.concatenate([rd, rr]) - fc.measurement_model(pos, vel, U, Ud))
    return float(w @ w)


def twls_single(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var, prior_position=None,
                *, n_reweight: int = 1, planar_tol: float = PLANAR_TOL, dual_tol: float = DUAL_TOL) -> dict:
    """One-problem TWLS (same algorithm and modes as :func:`twls_arrays`; no validation).

    Inputs unbatched (``[P, 3]``, ``[P-1]``, ``[P]``). Returns a dict with ``position``,
    ``velocity`` (``[3]``), the :class:`TwlsBatch` flags as scalars, ``frame`` (``[3, 3]``, rows = the
    plane axes, third = the normal), ``q_matrix`` (eq. 54-55 ``Q``), ``whiten`` (``L^-1`` of ``Q``) and
    ``lean`` (the cycle's :class:`LeanModel`); the last two ``None`` when no step needed them. In the in-between (dual)
    flatness band both modes are solved and the lower ML cost (eq. 49) wins, as in
    :func:`twls_arrays` (lean: about 4x fewer numpy calls than the batched path for one problem).
    """
    U, Ud = sensor_pos, sensor_vel
    rd, rr = range_diff, rate_diff
    _, S, R = np.linalg.svd(U[1:] - U[0])
    flat = S[2] / S[0]
    has_prior = prior_position is not None and np.isfinite(prior_position).all()
    dual = planar_tol <= flat < dual_tol
    first_planar = bool(flat < planar_tol)
    p_loc, q_loc, cond1, clamped, ambiguous, exact, R, Q, pre = _lean_core(
        U, Ud, rd, rr, range_var, rate_var, prior_position, R, first_planar, n_reweight)
    W = lm = None
    pos = U[0] + R.T @ p_loc
    vel = Ud[0] + R.T @ q_loc
    planar = first_planar
    refined = bool((planar and not exact) or cond1 > REFINE_CONDITION)
    if refined or dual or has_prior:
        W = _whiten_q(Q)
        lm = LeanModel("difference", U, Ud, np.concatenate([rd, rr]), W)
    if refined:
        pos, vel = _gn_lean(pos, vel, U, Ud, rd, rr, W,
                            ILL_CONDITIONED_GN_STEPS if cond1 > REFINE_CONDITION else NEAR_PLANAR_GN_STEPS, lm)
    if dual:
        pl, ql, c1p, clp, amb, _, _, _, _ = _lean_core(U, Ud, rd, rr, range_var, rate_var, prior_position, R,
                                                       True, n_reweight, pre)
        pp, vp = _gn_lean(U[0] + R.T @ pl, Ud[0] + R.T @ ql, U, Ud, rd, rr, W, NEAR_PLANAR_GN_STEPS, lm)
        c_full = _lean_cost(pos, vel, U, Ud, rd, rr, W, lm)
        c_pl = _lean_cost(pp, vp, U, Ud, rd, rr, W, lm)
        if np.isfinite(c_pl) and (c_pl < c_full or not np.isfinite(c_full)):
            pos, vel, p_loc, q_loc = pp, vp, pl, ql
            cond1, clamped, ambiguous, planar, refined = c1p, clp, amb, True, NEAR_PLANAR_GN_STEPS > 0
    if has_prior:
        cost = _lean_cost(pos, vel, U, Ud, rd, rr, W, lm)
        if not cost <= INCONSISTENT_COST:
            v0 = vel if np.isfinite(vel).all() else Ud[0]
            pp, vp = _gn_lean(np.asarray(prior_position, dtype=np.float64), v0, U, Ud, rd, rr, W,
                              ILL_CONDITIONED_GN_STEPS, lm)
            cp = _lean_cost(pp, vp, U, Ud, rd, rr, W, lm)
            if np.isfinite(cp) and not cp >= cost:
                pos, vel, refined = pp, vp, True
                p_loc = R @ (pos - U[0])
    r1n = float(np.linalg.norm(p_loc))
    elev = float(np.arcsin(min(abs(p_loc[2]) / r1n, 1.0))) if r1n > 0 else 0.0
    return dict(position=pos, velocity=vel, planar=bool(planar),
                flatness=float(flat), mirror_ambiguous=bool(ambiguous and planar),
                radicand_clamped=bool(clamped), elevation_rad=elev, stage1_condition=cond1, refined=refined,
                frame=R, whiten=W, q_matrix=Q, lean=lm)


def _whiten_q(Q):
    return la.inv(la.cholesky(Q))


def crlb_single(position, velocity, sensor_pos, sensor_vel, range_var, rate_var, *, whiten=None, lean=None):
    """Unbatched FIM -> (CRLB [6, 6] or inf diagonal, normalised condition number); lean path.
    ``whiten``: ``L^-1`` of eq. (54)-(55) ``Q`` when the caller has it (then ``F = (W D)^T (W D)``);
    ``lean``: the cycle's difference-model :class:`LeanModel` (same whitening)."""
    if whiten is not None or lean is not None:
        lm = lean if lean is not None else LeanModel("difference", sensor_pos, sensor_vel,
                                                     np.zeros(whiten.shape[0]), whiten)
        F = lm.information(np.concatenate([position, velocity]))
    else:
        D = fc.jacobian(position, velocity, sensor_pos, sensor_vel)
        m = D.shape[0] // 2
        Q = np.zeros((2 * m, 2 * m))
        Q[:m, :m] = _q_dense(range_var)
        Q[m:, m:] = _q_dense(rate_var)
        F = D.T @ la.solve(Q, D)
    if not np.isfinite(F).all():
        return np.where(np.eye(6, dtype=bool), np.inf, 0.0), float("inf")
    d = np.sqrt(np.abs(np.diag(F))) + 1e-300
    Fs = F / (d[:, None] * d)
    ev = la.eigvalsh(Fs)
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    if not np.isfinite(cond) or cond > 1e15:
        return np.where(np.eye(6, dtype=bool), np.inf, 0.0), cond
    return la.inv(Fs) / (d[:, None] * d), cond
