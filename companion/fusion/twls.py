"""TWLS information-level fusion (eq. 40-47; Ho & Xu, IEEE TSP 52(9), 2004) and an ML fallback.

The MUAV (reference sensor, index 0) fuses the formation's range/range-rate
differences (eq. 40-41) into the obstacle state ``[s; s_dot]``.

Everything is solved in a local frame: origin at the MUAV's position and
velocity, axes ``R`` from the SVD of the sensor offsets (third axis = normal of
the best-fit sensor plane). With ``p = R (s - u_1)``, ``q = R (s_dot - u_dot_1)``,
``x_i = R (u_i - u_1)``, ``v_i = R (u_dot_i - u_dot_1)`` the pseudo-linear
equations of eq. (42)-(43) are (rows ``i = 2..P``)

    r_i1^2 - |x_i|^2             = -2 [x_i^T, r_i1, 0, 0] phi1 + eps_r
    2 (r_i1 rdot_i1 - v_i^T x_i) = -2 [v_i^T, rdot_i1, x_i^T, r_i1] phi1 + eps_v

with ``phi1 = [p; r_1; q; rdot_1]`` (8 unknowns, so ``P >= 5``).

Modes
-----
``full`` (sensors not coplanar): textbook Ho & Xu. Stage 1 WLS with ``W1 = Q^-1``,
re-weighted (once by default) with ``W1 = (B1 Q B1^T)^-1``, ``B1 = [[B, 0], [B_dot, B]]``,
``B = 2 diag(r_i)``, ``B_dot = 2 diag(rdot_i)``. Stage 2 (eq. 47) estimates
``phi2 = [p (.) p; p (.) q]`` from ``phi1`` with weights from
``B2 = [[2 Bt, 0], [Bt_dot, Bt]]``; eq. (44)-(46) take the square root with the
sign of the stage-1 position. Deviation: stage 2 is solved in a frame rotated
(a Householder reflection) so that the stage-1 ``p`` lies along ``(1,1,1)``:
no component of ``p`` is then near zero, so ``B2`` stays invertible and the sign
of eq. (46) is unambiguous. (Eq. 46 as printed takes the sign of
``zeta_2(1:3) - u_1``, the squares; the sign must come from the stage-1
position ``zeta_1(1:3) - u_1`` as in Ho & Xu.)

``planar`` (sensors coplanar, e.g. the paper's nominal formation, constraint
57b, flying a common velocity): the stage-1 columns of ``p_n`` and ``q_n`` (the
out-of-plane components) vanish and the textbook ``G1`` is singular. Stage 1 is
solved for the 6 in-plane unknowns ``[p_a, p_b, r_1, q_a, q_b, rdot_1]``; stage 2
recovers ``p_n = +-sqrt(r_1^2 - p_a^2 - p_b^2)`` and
``q_n = (r_1 rdot_1 - p_a q_a - p_b q_b) / p_n``; the mirror sign comes from the
predicted obstacle state (flagged ``mirror_ambiguous`` when there is none). Small
out-of-plane offsets/velocities are carried as known terms from the previous
iterate (fixed point), so near-planar formations use this mode too.

Covariance: the returned covariance is the CRLB (eq. 48-55) evaluated at the
estimate, which is what Ho & Xu show the TWLS covariance equals at small
noise; ``scripts/bench_fusion.py`` measures how close the actual error is.

Modules: this one holds the batched TWLS core (:func:`twls_arrays`, :func:`gauss_newton_polish`) and
re-exports the rest of the public API, split by job: :mod:`~companion.fusion.twls_common` (constants,
validation), :mod:`~companion.fusion.twls_lean` (one-problem TWLS and CRLB), :mod:`~companion.fusion.ml`
(Levenberg-Marquardt fallback), :mod:`~companion.fusion.fuse` (:func:`fuse_reports`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.fusion import formation_crlb as fc
from companion.fusion.fuse import fuse_reports, reports_to_absolute, reports_to_arrays
from companion.fusion.ml import ml_fix
from companion.fusion.obstacle import POS, VEL
from companion.fusion.twls_common import (MIN_SENSORS_TWLS, MIN_SENSORS_ML, DUPLICATE_TOL_M, PLANAR_TOL,
                                          NEAR_PLANAR_GN_STEPS, COPLANAR_TOL_M, COPLANAR_TOL_MPS,
                                          REFINE_CONDITION, ILL_CONDITIONED_GN_STEPS, INCONSISTENT_COST,
                                          GN_MAX_STEP_FRACTION, DUAL_TOL, MIN_ELEVATION_RAD, MAX_RANGE_M,
                                          MAX_FIM_CONDITION, validate_arrays)
from companion.fusion.twls_lean import crlb_single, twls_single

#: Public API of this module (the batched core here; the rest re-exported from the split modules).
__all__ = ["MIN_SENSORS_TWLS", "MIN_SENSORS_ML", "DUPLICATE_TOL_M", "PLANAR_TOL", "NEAR_PLANAR_GN_STEPS",
           "COPLANAR_TOL_M", "COPLANAR_TOL_MPS", "REFINE_CONDITION", "ILL_CONDITIONED_GN_STEPS", "INCONSISTENT_COST",
           "GN_MAX_STEP_FRACTION", "DUAL_TOL", "MIN_ELEVATION_RAD", "MAX_RANGE_M", "MAX_FIM_CONDITION",
           "validate_arrays", "TwlsBatch", "twls_arrays", "whitened_cost", "gauss_newton_polish", "twls_single",
           "crlb_single", "ml_fix", "fuse_reports", "reports_to_arrays", "reports_to_absolute"]


# ----------------------------------------------------------------------------------------
# batched TWLS core
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TwlsBatch:
    """Batched TWLS output; every array has leading dimension N."""

    position: np.ndarray          #: [N, 3] m, ENU
    velocity: np.ndarray          #: [N, 3] m/s, ENU
    planar: np.ndarray            #: [N] bool, planar mode used (textbook stage 1 singular)
    flatness: np.ndarray          #: [N] out-of-plane / largest singular value of the sensor offsets
    mirror_ambiguous: np.ndarray  #: [N] bool, planar mode without a prior to pick the mirror sign
    radicand_clamped: np.ndarray  #: [N] bool, r1^2 - p_a^2 - p_b^2 < 0 was clamped to 0
    elevation_rad: np.ndarray     #: [N] obstacle elevation over the best-fit sensor plane (from MUAV)
    stage1_condition: np.ndarray  #: [N] condition number of the scaled stage-1 normal matrix
    refined: np.ndarray           #: [N] bool, Gauss-Newton steps on eq. (49) were applied


def _frames(X):
    """Right singular vectors of the offsets ``X [N, P-1, 3]``: rows = axes (3rd = normal)."""
    _, S, Vh = np.linalg.svd(X, full_matrices=True)
    Vh[Vh[:, 2, 2] < 0, 2] *= -1.0          # normal points up (default mirror side: above)
    Vh[np.linalg.det(Vh) < 0, 1] *= -1.0    # proper rotation
    return Vh, S


def _robust_inv(M):
    """Batched inverse that never raises: singular rows -> pseudo-inverse, hopeless rows -> NaN."""
    try:
        return np.linalg.inv(M)
    except np.linalg.LinAlgError:
        pass
    out = np.full_like(M, np.nan)
    flat_in = M.reshape((-1,) + M.shape[-2:])
    flat_out = out.reshape(flat_in.shape)
    for i in range(flat_in.shape[0]):
        if not np.all(np.isfinite(flat_in[i])):
            continue
        try:
            flat_out[i] = np.linalg.inv(flat_in[i])
        except np.linalg.LinAlgError:
            try:
                flat_out[i] = np.linalg.pinv(flat_in[i])
            except np.linalg.LinAlgError:
                pass
    return out


def _wls(G, W, h):
    """Batched WLS ``(G^T W G)^-1 G^T W h``; returns solution, inverse normal matrix, condition."""
    GtW = np.swapaxes(G, -1, -2) @ W
    N = GtW @ G
    # scale to unit diagonal for the solve and the condition figure
    d = np.sqrt(np.clip(np.diagonal(N, axis1=-2, axis2=-1), 1e-300, None))
    Ns = N / d[..., :, None] / d[..., None, :]
    rhs = (GtW @ h[..., None])[..., 0] / d
    Nsi = _robust_inv(Ns)
    x = (Nsi @ rhs[..., None])[..., 0] / d
    cov = Nsi / d[..., :, None] / d[..., None, :]
    return x, cov, Ns


def _cond(Ns):
    bad = ~np.all(np.isfinite(Ns), axis=(-2, -1))
    if np.any(bad):
        Ns = Ns.copy()
        Ns[bad] = np.eye(Ns.shape[-1]) * np.array([1.0] + [0.0] * (Ns.shape[-1] - 1))
    ev = np.linalg.eigvalsh(Ns)
    lo = ev[..., 0]
    return np.where(lo > 0, ev[..., -1] / np.where(lo > 0, lo, 1.0), np.inf)


def _stage1_weight(r_i, rd_i, Qr, Qv):
    """``W1 = (B1 Q B1^T)^-1``, ``B1 = [[B, 0], [B_dot, B]]`` with ``B = 2 diag(r_i)``."""
    Bd = 2.0 * r_i
    Bdd = 2.0 * rd_i
    m = r_i.shape[-1]
    C = np.empty(r_i.shape[:-1] + (2 * m, 2 * m))
    BQrB = Bd[..., :, None] * Qr * Bd[..., None, :]
    C[..., :m, :m] = BQrB
    C[..., :m, m:] = Bd[..., :, None] * Qr * Bdd[..., None, :]
    C[..., m:, :m] = np.swapaxes(C[..., :m, m:], -1, -2)
    C[..., m:, m:] = Bdd[..., :, None] * Qr * Bdd[..., None, :] + Bd[..., :, None] * Qv * Bd[..., None, :]
    return _robust_inv(C)


def _twls_full(x, v, rd, rr, Qr, Qv, Qinv, n_reweight):
    m = x.shape[-2]
    n = x.shape[0]
    G = np.zeros((n, 2 * m, 8))
    G[:, :m, 0:3] = -2.0 * x
    G[:, :m, 3] = -2.0 * rd
    G[:, m:, 0:3] = -2.0 * v
    G[:, m:, 3] = -2.0 * rr
    G[:, m:, 4:7] = -2.0 * x
    G[:, m:, 7] = -2.0 * rd
    h = np.concatenate([rd**2 - np.einsum("nik,nik->ni", x, x),
                        2.0 * (rd * rr - np.einsum("nik,nik->ni", v, x))], axis=-1)
    W = Qinv
    for it in range(n_reweight + 1):
        phi, cov1, Ns = _wls(G, W, h)
        if it < n_reweight:
            W = _stage1_weight(rd + phi[:, 3:4], rr + phi[:, 7:8], Qr, Qv)
    cond1 = _cond(Ns)
    # rotate so that stage-1 p lies along (1,1,1): Householder reflection H
    p1 = phi[:, 0:3]
    a = p1 / np.linalg.norm(p1, axis=-1, keepdims=True)
    bvec = np.full(3, 1.0 / np.sqrt(3.0))
    wv = a - bvec
    wn = np.einsum("nk,nk->n", wv, wv)
    H = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    ok = wn > 1e-20
    H[ok] -= 2.0 * wv[ok, :, None] * wv[ok, None, :] / wn[ok, None, None]
    T = np.zeros((n, 8, 8))
    T[:, 0:3, 0:3] = H
    T[:, 3, 3] = 1.0
    T[:, 4:7, 4:7] = H
    T[:, 7, 7] = 1.0
    ph = (T @ phi[..., None])[..., 0]
    cv = T @ cov1 @ np.swapaxes(T, -1, -2)
    pp, r1, qq, rd1 = ph[:, 0:3], ph[:, 3], ph[:, 4:7], ph[:, 7]
    pr = np.concatenate([pp, r1[:, None]], axis=-1)     # [p; r1]
    qr_ = np.concatenate([qq, rd1[:, None]], axis=-1)   # [q; rd1]
    h2 = np.concatenate([pr**2, pr * qr_], axis=-1)
    G2 = np.zeros((8, 6))
    G2[0:3, 0:3] = np.eye(3)
    G2[3, 0:3] = 1.0
    G2[4:7, 3:6] = np.eye(3)
    G2[7, 3:6] = 1.0
    B2 = np.zeros((n, 8, 8))
    idx = np.arange(4)
    B2[:, idx, idx] = 2.0 * pr
    B2[:, 4 + idx, idx] = qr_
    B2[:, 4 + idx, 4 + idx] = pr
    C2 = B2 @ cv @ np.swapaxes(B2, -1, -2)
    W2 = _robust_inv(C2)
    phi2, _, _ = _wls(np.broadcast_to(G2, (n, 8, 6)), W2, h2)
    sgn = np.where(pp >= 0.0, 1.0, -1.0)                 # eq. (46), sign of the stage-1 position
    pf = sgn * np.sqrt(np.abs(phi2[:, 0:3]))             # eq. (44)
    qf = phi2[:, 3:6] / np.where(np.abs(pf) > 0, pf, 1.0)  # eq. (45)
    p_loc = np.einsum("nij,nj->ni", H, pf)                # H is its own inverse
    q_loc = np.einsum("nij,nj->ni", H, qf)
    return p_loc, q_loc, cond1


def _twls_planar(x, v, rd, rr, Qr, Qv, Qinv, n_reweight, prior_n):
    m = x.shape[-2]
    n = x.shape[0]
    G = np.zeros((n, 2 * m, 6))
    G[:, :m, 0:2] = -2.0 * x[..., 0:2]
    G[:, :m, 2] = -2.0 * rd
    G[:, m:, 0:2] = -2.0 * v[..., 0:2]
    G[:, m:, 2] = -2.0 * rr
    G[:, m:, 3:5] = -2.0 * x[..., 0:2]
    G[:, m:, 5] = -2.0 * rd
    h0 = np.concatenate([rd**2 - np.einsum("nik,nik->ni", x, x),
                         2.0 * (rd * rr - np.einsum("nik,nik->ni", v, x))], axis=-1)
    xn, vn = x[..., 2], v[..., 2]
    has_prior = np.isfinite(prior_n)
    sgn = np.where(has_prior, np.where(prior_n >= 0.0, 1.0, -1.0), 1.0)
    # known out-of-plane terms start from the prior's out-of-plane offset (0 without one)
    pn = np.where(has_prior, prior_n, 0.0)
    qn = np.zeros(n)
    W = Qinv
    n_iter = n_reweight + 1
    for it in range(n_iter):
        # known out-of-plane terms (zero for an exactly planar, common-velocity formation)
        h = h0 + np.concatenate([2.0 * xn * pn[:, None],
                                 2.0 * vn * pn[:, None] + 2.0 * xn * qn[:, None]], axis=-1)
        phi, _, Ns = _wls(G, W, h)
        pa, pb, r1, qa, qb, rd1 = (phi[:, k] for k in range(6))
        rad = r1**2 - pa**2 - pb**2
        clamped = rad < 0.0
        pn = sgn * np.sqrt(np.clip(rad, 0.0, None))
        safe = np.abs(pn) > 1e-9 * np.maximum(np.abs(r1), 1.0)
        qn = np.where(safe, (r1 * rd1 - pa * qa - pb * qb) / np.where(safe, pn, 1.0), 0.0)
        if it < n_iter - 1:
            W = _stage1_weight(rd + r1[:, None], rr + rd1[:, None], Qr, Qv)
    p_loc = np.stack([pa, pb, pn], axis=-1)
    q_loc = np.stack([qa, qb, qn], axis=-1)
    return p_loc, q_loc, _cond(Ns), clamped, ~has_prior


def twls_arrays(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var,
                prior_position=None, *, n_reweight: int = 1, planar_tol: float = PLANAR_TOL,
                dual_tol: float = DUAL_TOL, refine_steps: int | None = None,
                validate: bool = True) -> TwlsBatch:
    """Batched TWLS (eq. 40-47). Reference sensor is index 0 (the MUAV).

    Parameters: ``sensor_pos`` ``[N, P, 3]`` m ENU, ``sensor_vel`` ``[N, P, 3]`` m/s,
    ``range_diff`` ``[N, P-1]`` = ``r_i - r_1`` (m), ``rate_diff`` ``[N, P-1]`` =
    ``rdot_i - rdot_1`` (m/s), ``range_var``/``rate_var`` ``[N, P]`` per-UAV variances
    (m^2, m^2/s^2; Q from eq. 54-55), ``prior_position`` ``[N, 3]`` (predicted
    obstacle position, NaN rows = none) used only for the planar mirror sign.
    Unbatched inputs (no N axis) are accepted. Needs ``P >= 5``.

    Mode: ``planar`` when the sensor offsets' flatness (smallest/largest singular
    value) is below ``planar_tol``, ``full`` above ``dual_tol``; in between (tilted,
    nearly coplanar formations) both are computed and the one with the lower ML cost
    (eq. 49) is kept. ``refine_steps``: Gauss-Newton steps on eq. (49) after TWLS for
    every row (extension); ``None`` (default) applies ``NEAR_PLANAR_GN_STEPS`` only to
    rows solved in planar mode whose sensors are not exactly coplanar with a common
    velocity, ``ILL_CONDITIONED_GN_STEPS`` to rows whose stage-1 condition number exceeds
    ``REFINE_CONDITION``, and replaces a fix whose ML cost exceeds ``INCONSISTENT_COST``
    by Gauss-Newton from the prior when that fits better (flag ``refined``); ``0`` is
    plain TWLS everywhere.
    """
    if validate:
        arrs, _ = validate_arrays(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var,
                                  min_sensors=MIN_SENSORS_TWLS)
        U, Ud, rd, rr = arrs["sensor_pos"], arrs["sensor_vel"], arrs["range_diff"], arrs["rate_diff"]
        rv, vv = arrs["range_var"], arrs["rate_var"]
    else:
        U, Ud, rd, rr, rv, vv = (np.asarray(a, dtype=np.float64) for a in
                                 (sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var))
        if U.ndim == 2:
            U, Ud, rd, rr, rv, vv = (a[None] for a in (U, Ud, rd, rr, rv, vv))
    n, p = U.shape[:2]
    if prior_position is None:
        prior = np.full((n, 3), np.nan)
    else:
        prior = np.asarray(prior_position, dtype=np.float64)
        if prior.size != 3 * n:
            raise ValueError(f"prior_position must have shape (N, 3) = ({n}, 3) (NaN rows = none), "
                             f"got {prior.shape}")
        prior = prior.reshape(n, 3)
    X = U[:, 1:] - U[:, :1]
    V = Ud[:, 1:] - Ud[:, :1]
    R, S = _frames(X)
    flat = S[:, 2] / S[:, 0]
    x = np.einsum("nij,npj->npi", R, X)
    v = np.einsum("nij,npj->npi", R, V)
    Qr = fc.q_block(rv)
    Qv = fc.q_block(vv)
    Qinv = np.zeros((n, 2 * (p - 1), 2 * (p - 1)))
    Qinv[:, :p - 1, :p - 1] = fc.q_block_inverse(rv)
    Qinv[:, p - 1:, p - 1:] = fc.q_block_inverse(vv)
    planar = flat < planar_tol
    dual = (~planar) & (flat < dual_tol)
    p_loc = np.empty((n, 3))
    q_loc = np.empty((n, 3))
    cond1 = np.empty(n)
    clamped = np.zeros(n, dtype=bool)
    ambiguous = np.zeros(n, dtype=bool)
    if np.any(~planar):
        k = ~planar
        p_loc[k], q_loc[k], cond1[k] = _twls_full(x[k], v[k], rd[k], rr[k], Qr[k], Qv[k], Qinv[k], n_reweight)
    if np.any(planar):
        k = planar
        prior_n = np.einsum("nj,nj->n", R[k, 2], prior[k] - U[k, 0])
        p_loc[k], q_loc[k], cond1[k], clamped[k], ambiguous[k] = _twls_planar(
            x[k], v[k], rd[k], rr[k], Qr[k], Qv[k], Qinv[k], n_reweight, prior_n)
    pos = U[:, 0] + np.einsum("nji,nj->ni", R, p_loc)
    vel = Ud[:, 0] + np.einsum("nji,nj->ni", R, q_loc)
    inexact = planar & ((np.abs(x[..., 2]).max(-1) > COPLANAR_TOL_M) | (np.abs(v[..., 2]).max(-1) > COPLANAR_TOL_MPS))
    if refine_steps is None:
        ill = cond1 > REFINE_CONDITION
        refined = inexact | ill
        for rows, steps in ((inexact & ~ill, NEAR_PLANAR_GN_STEPS), (ill, ILL_CONDITIONED_GN_STEPS)):
            if np.any(rows):
                pos[rows], vel[rows] = gauss_newton_polish(
                    pos[rows], vel[rows], U[rows], Ud[rows], rd[rows], rr[rows], rv[rows], vv[rows], steps)
    elif refine_steps > 0:
        refined = np.ones(n, dtype=bool)
        pos, vel = gauss_newton_polish(pos, vel, U, Ud, rd, rr, rv, vv, refine_steps)
    else:
        refined = np.zeros(n, dtype=bool)
    if np.any(dual):
        k = dual
        prior_n = np.einsum("nj,nj->n", R[k, 2], prior[k] - U[k, 0])
        pl, ql, c1, clp, amb = _twls_planar(x[k], v[k], rd[k], rr[k], Qr[k], Qv[k], Qinv[k], n_reweight,
                                            prior_n)
        pp = U[k, 0] + np.einsum("nji,nj->ni", R[k], pl)
        vp = Ud[k, 0] + np.einsum("nji,nj->ni", R[k], ql)
        steps = NEAR_PLANAR_GN_STEPS if refine_steps is None else refine_steps
        if steps > 0:
            pp, vp = gauss_newton_polish(pp, vp, U[k], Ud[k], rd[k], rr[k], rv[k], vv[k], steps)
        c_full = whitened_cost(pos[k], vel[k], U[k], Ud[k], rd[k], rr[k], rv[k], vv[k])
        c_pl = whitened_cost(pp, vp, U[k], Ud[k], rd[k], rr[k], rv[k], vv[k])
        better = np.isfinite(c_pl) & ((c_pl < c_full) | ~np.isfinite(c_full))
        idx = np.flatnonzero(k)[better]
        pos[idx], vel[idx] = pp[better], vp[better]
        p_loc[idx], q_loc[idx] = pl[better], ql[better]
        cond1[idx], clamped[idx], ambiguous[idx] = c1[better], clp[better], amb[better]
        planar = planar.copy()
        planar[idx] = True
        refined[idx] = steps > 0
    if refine_steps is None:
        # consistency check: a fix whose ML cost (eq. 49) is far above its chi-square level is
        # replaced by Gauss-Newton from the prior when that fits the measurements better
        cost = whitened_cost(pos, vel, U, Ud, rd, rr, rv, vv)
        has_prior = np.all(np.isfinite(prior), axis=-1)
        bad = has_prior & ~(cost <= INCONSISTENT_COST)
        if np.any(bad):
            v0 = np.where(np.all(np.isfinite(vel[bad]), axis=-1, keepdims=True), vel[bad], Ud[bad, 0])
            pp, vp = gauss_newton_polish(prior[bad], v0, U[bad], Ud[bad], rd[bad], rr[bad], rv[bad], vv[bad],
                                         ILL_CONDITIONED_GN_STEPS)
            cp = whitened_cost(pp, vp, U[bad], Ud[bad], rd[bad], rr[bad], rv[bad], vv[bad])
            better = np.isfinite(cp) & ~(cp >= cost[bad])
            idx = np.flatnonzero(bad)[better]
            pos[idx], vel[idx] = pp[better], vp[better]
            refined[idx] = True
            p_loc[idx] = np.einsum("nij,nj->ni", R[idx], pos[idx] - U[idx, 0])
    r1 = np.linalg.norm(p_loc, axis=-1)
    elev = np.arcsin(np.clip(np.abs(p_loc[:, 2]) / np.where(r1 > 0, r1, 1.0), 0.0, 1.0))
    return TwlsBatch(position=pos, velocity=vel, planar=planar, flatness=flat,
                     mirror_ambiguous=ambiguous & planar, radicand_clamped=clamped,
                     elevation_rad=elev, stage1_condition=cond1, refined=refined)


def whitened_cost(position, velocity, sensor_pos, sensor_vel, range_diff, rate_diff, range_var,
                  rate_var) -> np.ndarray:
    """ML cost of eq. (49): ``(m - f(o))^T Q^-1 (m - f(o))``, batched ``[N]`` (dimensionless)."""
    m = np.concatenate([range_diff, rate_diff], axis=-1)
    e = m - fc.measurement_model(position, velocity, sensor_pos, sensor_vel)
    pm1 = range_diff.shape[-1]
    er, ev = e[..., :pm1], e[..., pm1:]
    qri = fc.q_block_inverse(range_var)
    qvi = fc.q_block_inverse(rate_var)
    return (np.einsum("ni,nij,nj->n", er, qri, er) + np.einsum("ni,nij,nj->n", ev, qvi, ev))


def gauss_newton_polish(position, velocity, sensor_pos, sensor_vel, range_diff, rate_diff, range_var,
                        rate_var, steps: int = 2):
    """Batched Gauss-Newton steps on eq. (49) from a TWLS fix (step halving if the cost rises).

    ``[N, 3]`` position/velocity in, ``[N, 3]`` out; rows whose FIM is singular are left as they are.
    """
    pos = np.array(position, dtype=np.float64)
    vel = np.array(velocity, dtype=np.float64)
    pm1 = range_diff.shape[-1]
    qri = fc.q_block_inverse(range_var)
    qvi = fc.q_block_inverse(rate_var)
    m = np.concatenate([range_diff, rate_diff], axis=-1)
    cost = whitened_cost(pos, vel, sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var)
    for _ in range(steps):
        D = fc.jacobian(pos, vel, sensor_pos, sensor_vel)
        e = m - fc.measurement_model(pos, vel, sensor_pos, sensor_vel)
        we = np.concatenate([np.einsum("nij,nj->ni", qri, e[:, :pm1]),
                             np.einsum("nij,nj->ni", qvi, e[:, pm1:])], axis=-1)
        F = fc.fim_unchecked(pos, vel, sensor_pos, sensor_vel, range_var, rate_var)
        g = np.einsum("nij,ni->nj", D, we)
        d = np.sqrt(np.clip(np.diagonal(F, axis1=-2, axis2=-1), 1e-300, None))
        step = (_robust_inv(F / d[:, :, None] / d[:, None, :]) @ (g / d)[..., None])[..., 0] / d
        ok = np.all(np.isfinite(step), axis=-1)
        step[~ok] = 0.0
        # trust region: a position step of at most GN_MAX_STEP_FRACTION of the range to the MUAV
        rng_m = np.linalg.norm(pos - sensor_pos[:, 0], axis=-1)
        sn = np.linalg.norm(step[:, POS], axis=-1)
        lim = GN_MAX_STEP_FRACTION * rng_m
        step *= np.where(sn > lim, lim / np.where(sn > 0, sn, 1.0), 1.0)[:, None]
        t = np.ones(len(pos))
        todo = np.ones(len(pos), dtype=bool)
        for _h in range(4):
            pn = pos + t[:, None] * step[:, POS]
            vn = vel + t[:, None] * step[:, VEL]
            cn = whitened_cost(pn, vn, sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var)
            acc = todo & np.isfinite(cn) & (cn <= cost)
            pos[acc], vel[acc], cost[acc] = pn[acc], vn[acc], cn[acc]
            todo &= ~acc
            if not np.any(todo):
                break
            t[todo] *= 0.5
    return pos, vel

