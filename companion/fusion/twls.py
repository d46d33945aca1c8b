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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.fusion import formation_crlb as fc
from companion.fusion.absolute import (MIN_SENSORS_ABSOLUTE, absolute_fix_covariance, difference_fix_covariance,
                                       sensor_cov_array)
from companion.fusion.models import (ABS_INCONSISTENT_COST, FUSION_MODELS, MIRROR_CHECK_FLATNESS, absolute_fix, difference_whitening,
                                     difference_polish, mirror_check, plane_frame)
from companion.fusion.mirror import gn_refine
from companion.fusion.obstacle import POS, VEL
from companion.records import FusionDiagnostics, ObstacleEstimate, RangeDopplerReport

#: Minimum sensors for TWLS stage 1 (8 unknowns from 2P-2 rows).
MIN_SENSORS_TWLS = 5
#: Minimum sensors for the ML fix (6 unknowns from 2P-2 rows).
MIN_SENSORS_ML = 4
#: Sensors closer than this (m) are duplicates.
DUPLICATE_TOL_M = 1e-6
#: Out-of-plane singular value / in-plane largest below which the planar mode is used.
PLANAR_TOL = 2e-2
#: Gauss-Newton steps (eq. 49) applied automatically after the planar mode when the sensors
#: are only nearly coplanar (the out-of-plane known terms come from the prior; the
#: fixed-point iteration on them alone is not stable for every geometry).
NEAR_PLANAR_GN_STEPS = 2
#: Out-of-plane offset / velocity below which a formation counts as exactly coplanar (round-off).
COPLANAR_TOL_M = 1e-9
COPLANAR_TOL_MPS = 1e-9
#: Stage-1 (scaled) condition number above which Gauss-Newton steps follow TWLS automatically.
REFINE_CONDITION = 1e8
#: Gauss-Newton steps after an ill-conditioned stage 1 (and from the prior after an inconsistent fix).
ILL_CONDITIONED_GN_STEPS = 6
#: ML cost (eq. 49, chi-square with 2P-8 dof for TWLS) above which a fix counts as inconsistent.
INCONSISTENT_COST = 1e3
#: Gauss-Newton trust region: largest position step as a fraction of the range to the MUAV.
GN_MAX_STEP_FRACTION = 0.1
#: Between PLANAR_TOL and this flatness both modes run and the lower ML cost wins.
DUAL_TOL = 0.3
#: Elevation of the obstacle over the sensor plane (rad) below which a planar fix is 'degenerate'.
MIN_ELEVATION_RAD = np.deg2rad(2.0)
#: A fix farther than this from the MUAV (m) is treated as a failed solve.
MAX_RANGE_M = 1e6
#: Normalised FIM condition number above which a fix is 'degenerate'.
MAX_FIM_CONDITION = 1e10


# ----------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------
def validate_arrays(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var,
                    min_sensors: int = 2):
    """Check shapes/finiteness/duplicates; returns float64 arrays with a batch axis.

    ``sensor_pos``/``sensor_vel`` ``[N, P, 3]`` or ``[P, 3]``; ``range_diff``/``rate_diff``
    ``[N, P-1]`` or ``[P-1]``; variances ``[N, P]`` or ``[P]`` (> 0). Raises ValueError
    naming the problem.
    """
    U = np.asarray(sensor_pos, dtype=np.float64)
    single = U.ndim == 2
    arrs = {"sensor_pos": U, "sensor_vel": np.asarray(sensor_vel, dtype=np.float64),
            "range_diff": np.asarray(range_diff, dtype=np.float64),
            "rate_diff": np.asarray(rate_diff, dtype=np.float64),
            "range_var": np.asarray(range_var, dtype=np.float64),
            "rate_var": np.asarray(rate_var, dtype=np.float64)}
    if single:
        arrs = {k: v[None] for k, v in arrs.items()}
    U = arrs["sensor_pos"]
    if U.ndim != 3 or U.shape[-1] != 3:
        raise ValueError(f"sensor_pos must have shape (P, 3) or (N, P, 3), got {np.shape(sensor_pos)}")
    n, p = U.shape[:2]
    want = {"sensor_vel": (n, p, 3), "range_diff": (n, p - 1), "rate_diff": (n, p - 1),
            "range_var": (n, p), "rate_var": (n, p)}
    for k, shp in want.items():
        if arrs[k].shape != shp:
            got = arrs[k].shape[1:] if single else arrs[k].shape
            exp = shp[1:] if single else shp
            raise ValueError(f"{k} must have shape {exp}, got {got}")
    for k, v in arrs.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{k} contains NaN or inf")
    for k in ("range_var", "rate_var"):
        if np.any(arrs[k] <= 0.0):
            raise ValueError(f"{k} must be > 0")
    if p < min_sensors:
        raise ValueError(f"need at least {min_sensors} UAVs for this method, got {p}")
    diff = U[:, :, None, :] - U[:, None, :, :]
    dist = np.sqrt(np.einsum("npqk,npqk->npq", diff, diff))
    dist[:, np.arange(p), np.arange(p)] = np.inf
    if np.any(dist < DUPLICATE_TOL_M):
        raise ValueError("duplicate UAV positions: two sensors closer than "
                         f"{DUPLICATE_TOL_M} m make the differences degenerate")
    return arrs, single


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


# ----------------------------------------------------------------------------------------
# lean single-problem TWLS (same algorithm as twls_arrays, fewer numpy calls: per-cycle latency)
# ----------------------------------------------------------------------------------------
def _q_dense(var):
    m = var.size - 1
    q = np.full((m, m), var[0])
    q.flat[::m + 1] += var[1:]
    return q


def _wls1(G, C, h):
    """``(G^T C^-1 G)^-1 G^T C^-1 h`` for one problem via one solve with ``C``; returns phi, N."""
    Z = np.linalg.solve(C, np.column_stack([G, h]))
    Gt = G.T
    N = Gt @ Z[:, :-1]
    d = np.sqrt(np.abs(np.diag(N))) + 1e-300
    Ns = N / np.outer(d, d)
    phi = np.linalg.solve(Ns, (Gt @ Z[:, -1]) / d) / d
    return phi, Ns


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


def _lean_core(U, Ud, rd, rr, range_var, rate_var, prior_position, R, planar: bool, n_reweight: int):
    """One TWLS solve in one mode (no Gauss-Newton): ``(p_loc, q_loc, cond1, clamped, ambiguous,
    exact, R, Q)`` in the plane frame ``R`` (adjusted to a proper, upward rotation)."""
    R = R.copy()
    X = U[1:] - U[0]
    V = Ud[1:] - Ud[0]
    if R[2, 2] < 0:
        R[2] = -R[2]
    if np.linalg.det(R) < 0:
        R[1] = -R[1]
    x = X @ R.T
    v = V @ R.T
    m = rd.size
    Q = np.zeros((2 * m, 2 * m))
    Q[:m, :m] = _q_dense(range_var)
    Q[m:, m:] = _q_dense(rate_var)
    h0 = np.concatenate([rd * rd - (x * x).sum(1), 2.0 * (rd * rr - (v * x).sum(1))])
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
        if prior_position is None or not np.all(np.isfinite(prior_position)):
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
            phi, Ns = _wls1(G, C, h)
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
            phi, Ns = _wls1(G, C, h0)
            if it < n_reweight:
                C = _c1(rd + phi[3], rr + phi[7], Q)
        d = np.sqrt(np.abs(np.diag(Ns)))  # noqa: F841  (Ns is already scaled)
        cov1 = np.linalg.inv(G.T @ np.linalg.solve(C, G))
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
        G2 = np.zeros((8, 6))
        G2[0:3, 0:3] = np.eye(3)
        G2[3, 0:3] = 1.0
        G2[4:7, 3:6] = np.eye(3)
        G2[7, 3:6] = 1.0
        phi2, _ = _wls1(G2, B2 @ cv @ B2.T, h2)
        sg = np.where(ph[0:3] >= 0.0, 1.0, -1.0)
        pf = sg * np.sqrt(np.abs(phi2[0:3]))
        qf = phi2[3:6] / np.where(np.abs(pf) > 0, pf, 1.0)
        p_loc = H @ pf
        q_loc = H @ qf
    ev = np.linalg.eigvalsh(Ns)
    cond1 = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    exact_out = bool(planar and exact)
    return p_loc, q_loc, cond1, bool(clamped), bool(ambiguous), exact_out, R, Q


def _gn_lean(pos, vel, U, Ud, rd, rr, W, steps: int):
    """Unbatched :func:`gauss_newton_polish` (same steps: scaled normal equations, trust region
    ``GN_MAX_STEP_FRACTION``, 4 halvings) with the whitening ``W = L^-1`` of eq. (54)-(55) ``Q``."""
    z = np.concatenate([rd, rr])
    x, _ = gn_refine(np.concatenate([pos, vel]), lambda y: fc.measurement_model(y[POS], y[VEL], U, Ud),
                     lambda y: fc.jacobian(y[POS], y[VEL], U, Ud), z, W, steps, U[0])
    return x[POS], x[VEL]


def _lean_cost(pos, vel, U, Ud, rd, rr, W) -> float:
    w = W @ (np.concatenate([rd, rr]) - fc.measurement_model(pos, vel, U, Ud))
    return float(w @ w)


def twls_single(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var, prior_position=None,
                *, n_reweight: int = 1, planar_tol: float = PLANAR_TOL, dual_tol: float = DUAL_TOL) -> dict:
    """One-problem TWLS (same algorithm and modes as :func:`twls_arrays`; no validation).

    Inputs unbatched (``[P, 3]``, ``[P-1]``, ``[P]``). Returns a dict with ``position``,
    ``velocity`` (``[3]``) and the :class:`TwlsBatch` flags as scalars. In the in-between (dual)
    flatness band both modes are solved and the lower ML cost (eq. 49) wins, as in
    :func:`twls_arrays` (lean: about 4x fewer numpy calls than the batched path for one problem).
    """
    U, Ud = sensor_pos, sensor_vel
    rd, rr = range_diff, rate_diff
    _, S, R = np.linalg.svd(U[1:] - U[0])
    flat = S[2] / S[0]
    has_prior = prior_position is not None and np.all(np.isfinite(prior_position))
    dual = planar_tol <= flat < dual_tol
    first_planar = bool(flat < planar_tol)
    p_loc, q_loc, cond1, clamped, ambiguous, exact, R, Q = _lean_core(
        U, Ud, rd, rr, range_var, rate_var, prior_position, R, first_planar, n_reweight)
    W = None
    pos = U[0] + R.T @ p_loc
    vel = Ud[0] + R.T @ q_loc
    planar = first_planar
    refined = bool((planar and not exact) or cond1 > REFINE_CONDITION)
    if refined:
        W = _whiten_q(Q)
        pos, vel = _gn_lean(pos, vel, U, Ud, rd, rr, W,
                            ILL_CONDITIONED_GN_STEPS if cond1 > REFINE_CONDITION else NEAR_PLANAR_GN_STEPS)
    if dual:
        W = _whiten_q(Q) if W is None else W
        pl, ql, c1p, clp, amb, _, _, _ = _lean_core(U, Ud, rd, rr, range_var, rate_var, prior_position, R,
                                                    True, n_reweight)
        pp, vp = _gn_lean(U[0] + R.T @ pl, Ud[0] + R.T @ ql, U, Ud, rd, rr, W, NEAR_PLANAR_GN_STEPS)
        c_full = _lean_cost(pos, vel, U, Ud, rd, rr, W)
        c_pl = _lean_cost(pp, vp, U, Ud, rd, rr, W)
        if np.isfinite(c_pl) and (c_pl < c_full or not np.isfinite(c_full)):
            pos, vel, p_loc, q_loc = pp, vp, pl, ql
            cond1, clamped, ambiguous, planar, refined = c1p, clp, amb, True, NEAR_PLANAR_GN_STEPS > 0
    if has_prior:
        W = _whiten_q(Q) if W is None else W
        cost = _lean_cost(pos, vel, U, Ud, rd, rr, W)
        if not cost <= INCONSISTENT_COST:
            v0 = vel if np.all(np.isfinite(vel)) else Ud[0]
            pp, vp = _gn_lean(np.asarray(prior_position, dtype=np.float64), v0, U, Ud, rd, rr, W,
                              ILL_CONDITIONED_GN_STEPS)
            cp = _lean_cost(pp, vp, U, Ud, rd, rr, W)
            if np.isfinite(cp) and not cp >= cost:
                pos, vel, refined = pp, vp, True
                p_loc = R @ (pos - U[0])
    r1n = float(np.linalg.norm(p_loc))
    elev = float(np.arcsin(min(abs(p_loc[2]) / r1n, 1.0))) if r1n > 0 else 0.0
    return dict(position=pos, velocity=vel, planar=bool(planar),
                flatness=float(flat), mirror_ambiguous=bool(ambiguous and planar),
                radicand_clamped=bool(clamped), elevation_rad=elev, stage1_condition=cond1, refined=refined)


def _whiten_q(Q):
    return np.linalg.inv(np.linalg.cholesky(Q))


def crlb_single(position, velocity, sensor_pos, sensor_vel, range_var, rate_var):
    """Unbatched FIM -> (CRLB [6, 6] or inf diagonal, normalised condition number); lean path."""
    D = fc.jacobian(position, velocity, sensor_pos, sensor_vel)
    m = D.shape[0] // 2
    Q = np.zeros((2 * m, 2 * m))
    Q[:m, :m] = _q_dense(range_var)
    Q[m:, m:] = _q_dense(rate_var)
    F = D.T @ np.linalg.solve(Q, D)
    if not np.all(np.isfinite(F)):
        return np.where(np.eye(6, dtype=bool), np.inf, 0.0), float("inf")
    d = np.sqrt(np.abs(np.diag(F))) + 1e-300
    Fs = F / np.outer(d, d)
    ev = np.linalg.eigvalsh(Fs)
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    if not np.isfinite(cond) or cond > 1e15:
        return np.where(np.eye(6, dtype=bool), np.inf, 0.0), cond
    return np.linalg.inv(Fs) / np.outer(d, d), cond


# ----------------------------------------------------------------------------------------
# iterative ML fallback (Gauss-Newton / Levenberg-Marquardt)
# ----------------------------------------------------------------------------------------
def ml_fix(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var, initial_state,
           *, max_iter: int = 50, tol: float = 1e-10, validate: bool = True):
    """ML estimate of ``[s; s_dot]`` by Levenberg-Marquardt on eq. (49), started at ``initial_state``.

    Unbatched: ``sensor_pos`` ``[P, 3]``, ..., ``initial_state`` ``[6]`` (the predicted
    obstacle state). Works down to ``P = 4`` (6 equations, 6 unknowns). Returns
    ``(state [6], iterations, converged, final_cost)``; cost is the whitened squared residual.
    """
    if validate:
        arrs, _ = validate_arrays(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var,
                                  min_sensors=MIN_SENSORS_ML)
        U, Ud = arrs["sensor_pos"][0], arrs["sensor_vel"][0]
        meas = np.concatenate([arrs["range_diff"][0], arrs["rate_diff"][0]])
        rv, vv = arrs["range_var"][0], arrs["rate_var"][0]
    else:
        U, Ud = np.asarray(sensor_pos, float), np.asarray(sensor_vel, float)
        meas = np.concatenate([range_diff, rate_diff])
        rv, vv = np.asarray(range_var, float), np.asarray(rate_var, float)
    x = np.asarray(initial_state, dtype=np.float64)
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"initial_state must be a finite (6,) obstacle state, got shape {x.shape}")
    L = np.linalg.cholesky(fc.q_matrix(rv, vv))

    def resid(z):
        res = meas - fc.measurement_model(z[POS], z[VEL], U, Ud)
        return np.linalg.solve(L, res)

    e = resid(x)
    cost = float(e @ e)
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        J = np.linalg.solve(L, fc.jacobian(x[POS], x[VEL], U, Ud))
        JtJ = J.T @ J
        g = J.T @ e
        improved = False
        for _ in range(20):
            A = JtJ + lam * np.diag(np.diag(JtJ) + 1e-12)
            try:
                step = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            xn = x + step
            en = resid(xn)
            cn = float(en @ en)
            if np.isfinite(cn) and cn <= cost:
                x, e, cost = xn, en, cn
                lam = max(lam / 10.0, 1e-12)
                improved = True
                break
            lam *= 10.0
        if not improved or np.linalg.norm(step) <= tol * (1.0 + np.linalg.norm(x)):
            converged = improved or cost < 1e-20
            break
    return x, it, converged, cost


# ----------------------------------------------------------------------------------------
# record-level API
# ----------------------------------------------------------------------------------------
def reports_to_arrays(reports: Sequence[RangeDopplerReport], reference_id: int | None = None):
    """Reports -> ``(ids, U [P,3], Ud [P,3], range_diff [P-1], rate_diff [P-1], range_var [P],
    rate_var [P])`` with the reference (MUAV) first (eq. 40-41)."""
    reps = list(reports)
    for r in reps:
        if not isinstance(r, RangeDopplerReport):
            raise ValueError(f"reports must be RangeDopplerReport records, got {type(r).__name__}")
    if not reps:
        raise ValueError("reports is empty")
    ids = [r.uav_id for r in reps]
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate uav_id in reports: {ids}")
    ref = ids[0] if reference_id is None else int(reference_id)
    if ref not in ids:
        raise ValueError(f"reference_id {ref} not among the reports' uav_ids {ids}")
    reps.sort(key=lambda r: (r.uav_id != ref))   # stable: reference first, others in given order
    U = np.array([r.sensor_position_enu_m for r in reps])
    Ud = np.array([r.sensor_velocity_enu_mps for r in reps])
    rng_m = np.array([r.range_m for r in reps])
    rate = np.array([r.range_rate_mps for r in reps])
    rv = np.array([r.range_var_m2 for r in reps])
    vv = np.array([r.range_rate_var_m2ps2 for r in reps])
    return (tuple(r.uav_id for r in reps), U, Ud, rng_m[1:] - rng_m[0], rate[1:] - rate[0], rv, vv)


def reports_to_absolute(reports: Sequence[RangeDopplerReport], reference_id: int | None = None):
    """Reports -> ``(ids, U [P,3], Ud [P,3], ranges [P], rates [P], range_var [P], rate_var [P])``,
    the reference (MUAV) first, absolute ranges (m) and range rates (m/s) (absolute model)."""
    ids, U, Ud, _, _, rv, vv = reports_to_arrays(reports, reference_id)
    by_id = {r.uav_id: r for r in reports}
    rng_m = np.array([by_id[i].range_m for i in ids])
    rate = np.array([by_id[i].range_rate_mps for i in ids])
    return ids, U, Ud, rng_m, rate, rv, vv


def _prior_arrays(prior: ObstacleEstimate | None):
    """``(state [6], covariance [6, 6])`` of a usable prior, else ``(None, None)``."""
    if prior is None or not np.all(np.isfinite(prior.state)):
        return None, None
    cov = np.asarray(prior.covariance)
    return prior.state, (cov if np.all(np.isfinite(cov)) else None)


def fuse_reports(reports: Sequence[RangeDopplerReport], prior: ObstacleEstimate | None = None, *,
                 reference_id: int | None = None, method: str = "auto",
                 time_s: float | None = None, model: str = "difference",
                 sensor_pos_cov=None) -> tuple[ObstacleEstimate, FusionDiagnostics]:
    """Fuse one cycle of range/Doppler reports into an :class:`ObstacleEstimate`.

    ``model``: ``"difference"`` (the paper's eq. 40-47: TWLS on the differences against the
    reference) or ``"absolute"`` (:mod:`companion.fusion.absolute`: the ``2P`` monostatic ranges
    and rates, Gauss-Newton ML from a closed-form start, ``P >= 3``; ``method`` must be ``"auto"``).
    ``method`` (difference model): ``"auto"`` (TWLS for ``P >= 5``; ML from ``prior`` for ``P = 4``;
    ``"unobservable"`` below 4 or at ``P = 4`` without a prior), ``"twls"`` (needs
    ``P >= 5``), ``"ml"`` (needs ``P >= 4`` and ``prior``). ``prior`` should already be
    predicted to the reports' time (:func:`companion.fusion.obstacle.predict_estimate`);
    its mean and covariance pick the mirror hypothesis of a nearly coplanar formation
    (:mod:`companion.fusion.mirror`: status ``"ambiguous"`` when they cannot) and it starts the
    ML fix. ``sensor_pos_cov``: navigation error of the UAV positions, ``None`` (default: none),
    a scalar / ``[P]`` isotropic variance (m^2) or ``[P, 3, 3]`` covariances in the reports'
    order; it enters the weights and the returned covariance (:func:`absolute.absolute_covariance`).
    Valid but poor geometry never raises: it is reported through ``status="degenerate"`` and
    the diagnostics. Returned covariance: the model's CRLB at the fix (``C + d d^T`` when ambiguous).
    """
    if model not in FUSION_MODELS:
        raise ValueError(f"model must be one of {'/'.join(FUSION_MODELS)}, got {model!r}")
    if method not in ("auto", "twls", "ml"):
        raise ValueError(f"method must be auto/twls/ml, got {method!r}")
    if model == "absolute" and method != "auto":
        raise ValueError(f"method {method!r} is a difference-model method; the absolute model takes 'auto'")
    ids, U, Ud, rdf, rrf, rv, vv = reports_to_arrays(reports, reference_id)
    p = len(ids)
    if sensor_pos_cov is not None and np.ndim(sensor_pos_cov) > 0:
        order = {r.uav_id: k for k, r in enumerate(reports)}
        sensor_pos_cov = np.asarray(sensor_pos_cov, dtype=np.float64)
        if sensor_pos_cov.shape[:1] == (p,):
            sensor_pos_cov = sensor_pos_cov[[order[i] for i in ids]]
    sig = sensor_cov_array(sensor_pos_cov, p)
    t = float(reports[0].time_s if len(reports) == 1 else sorted(r.time_s for r in reports)[len(reports) // 2]) \
        if time_s is None else float(time_s)
    need = {"twls": MIN_SENSORS_TWLS, "ml": MIN_SENSORS_ML}.get(method, 0)
    if p < need:
        raise ValueError(f"method {method!r} needs at least {need} UAVs, got {p}")
    if method == "ml" and prior is None:
        raise ValueError("method 'ml' needs a prior (predicted obstacle state) to start from")
    if p >= 2:
        diff = U[:, None, :] - U[None, :, :]
        dist = np.sqrt((diff * diff).sum(-1)) + np.eye(p) * 1e300
        if dist.min() < DUPLICATE_TOL_M:
            raise ValueError("duplicate UAV positions: two sensors closer than "
                             f"{DUPLICATE_TOL_M} m make the differences degenerate")
    use = method
    if model == "absolute":
        use = "absolute" if p >= MIN_SENSORS_ABSOLUTE else "none"
    elif method == "auto":
        if p >= MIN_SENSORS_TWLS:
            use = "twls"
        elif p >= MIN_SENSORS_ML and prior is not None:
            use = "ml"
        else:
            use = "none"
    if use == "none":
        if prior is not None:
            pos, vel, cov = prior.position_enu_m, prior.velocity_enu_mps, prior.covariance
        else:
            pos, vel, cov = np.zeros(3), np.zeros(3), np.where(np.eye(6, dtype=bool), np.inf, 0.0)
        est = ObstacleEstimate(time_s=t, position_enu_m=pos, velocity_enu_mps=vel, covariance=cov,
                               status="unobservable", method="none", n_sensors=p)
        need_txt = (f"{MIN_SENSORS_ABSOLUTE} for the absolute model" if model == "absolute" else
                    f"{MIN_SENSORS_TWLS} for TWLS, {MIN_SENSORS_ML} with a prior for ML")
        diag = FusionDiagnostics(method="none", n_sensors=p, status="unobservable", model=model,
                                 reason=f"{p} UAVs (need {need_txt})")
        return est, diag
    prior_state, prior_cov = _prior_arrays(prior)
    flags = {}
    chol = z = None
    iters = 0
    converged = True
    if use == "absolute":
        _, _, _, rng_m, rate, _, _ = reports_to_absolute(reports, reference_id)
        z = np.concatenate([rng_m, rate])
        with np.errstate(all="ignore"):
            try:
                fx = absolute_fix(U, Ud, rng_m, rate, rv, vv, prior_state, sig)
            except np.linalg.LinAlgError:
                fx = None
        if fx is None:
            pos, vel, frame, flat = np.full(3, np.nan), np.full(3, np.nan), np.eye(3), 0.0
        else:
            pos, vel, chol, frame, flat = fx["state"][POS], fx["state"][VEL], fx["whiten"], fx["frame"], fx["flatness"]
            converged = bool(fx["cost"] <= ABS_INCONSISTENT_COST)
        flags = dict(planar=bool(flat < PLANAR_TOL), flatness=float(flat))
        mname = "absolute"
    elif use == "twls":
        prior_pos = None if prior is None else prior.position_enu_m
        with np.errstate(all="ignore"):
            try:
                flags = twls_single(U, Ud, rdf, rrf, rv, vv, prior_pos)
            except np.linalg.LinAlgError:
                flags = dict(position=np.full(3, np.nan), velocity=np.full(3, np.nan), planar=False,
                             stage1_condition=float("inf"))
        pos, vel = flags.pop("position"), flags.pop("velocity")
        mname = "twls-planar" if flags["planar"] else "twls-full"
    else:
        with np.errstate(all="ignore"):
            state, iters, converged, _ = ml_fix(U, Ud, rdf, rrf, rv, vv, prior.state, validate=False)
        pos, vel = state[POS], state[VEL]
        mname = "ml"
    if use != "absolute" and sig is not None and np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)):
        with np.errstate(all="ignore"):
            try:
                st, _, chol = difference_polish(np.concatenate([pos, vel]), U, Ud, rdf, rrf, rv, vv, sig)
                pos, vel = st[POS], st[VEL]
            except np.linalg.LinAlgError:
                chol = None
    finite = bool(np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))
                  and np.linalg.norm(pos - U[0]) < MAX_RANGE_M)
    if not finite:            # rank loss produced no usable fix: keep the prior (or the origin)
        pos = prior.position_enu_m if prior is not None else U[0].copy()
        vel = prior.velocity_enu_mps if prior is not None else Ud[0].copy()
    with np.errstate(all="ignore"):
        try:
            if use == "absolute" and finite:
                cov, cond = fx["covariance"], fx["condition"]
            elif use == "absolute":
                cov, cond = absolute_fix_covariance(np.concatenate([pos, vel]), U, Ud, rv, vv, sig)
            elif sig is not None:
                cov, cond = difference_fix_covariance(np.concatenate([pos, vel]), U, Ud, rv, vv, sig)
            else:
                cov, cond = crlb_single(pos, vel, U, Ud, rv, vv)
        except np.linalg.LinAlgError:
            cov, cond = np.where(np.eye(6, dtype=bool), np.inf, 0.0), float("inf")
    elev = flags.get("elevation_rad")
    if use == "absolute" or elev is None:
        frame = plane_frame(U)[0] if use != "absolute" or fx is None else frame
        rel = pos - U[0]
        rn = float(np.linalg.norm(rel))
        elev = float(np.arcsin(min(abs(float(frame[2] @ rel)) / rn, 1.0))) if rn > 0 else 0.0
        flags["elevation_rad"] = elev
    degenerate = (not finite or cond > MAX_FIM_CONDITION or not np.all(np.isfinite(cov)) or not converged
                  or flags.get("radicand_clamped", False)
                  or (flags.get("planar", False) and flags["elevation_rad"] < MIN_ELEVATION_RAD))
    # mirror hypotheses of a nearly coplanar formation (both models)
    mirror = None
    flat = flags.get("flatness", float("nan"))
    if finite and not degenerate and p >= 3 and np.isfinite(flat) and flat < MIRROR_CHECK_FLATNESS:
        with np.errstate(all="ignore"):
            try:
                if use != "absolute":
                    z = np.concatenate([rdf, rrf])
                    if chol is None:
                        chol = difference_whitening(U, Ud, rv, vv)
                    frame = plane_frame(U)[0]
                mirror = mirror_check("absolute" if use == "absolute" else "difference",
                                      np.concatenate([pos, vel]), cov, U, Ud, z, chol, rv, vv, sig, frame,
                                      prior_state, prior_cov)
            except np.linalg.LinAlgError:
                mirror = None
        if mirror is not None:
            pos, vel, cov = mirror.state[POS], mirror.state[VEL], mirror.covariance
    reasons = []
    if not finite:
        reasons.append("no finite fix (rank loss); position/velocity are the prior's")
    if cond > MAX_FIM_CONDITION:
        reasons.append(f"FIM condition {cond:.3g} > {MAX_FIM_CONDITION:.0e}")
    if flags.get("radicand_clamped"):
        reasons.append("out-of-plane radicand < 0 (obstacle in the sensor plane)")
    if flags.get("planar") and flags["elevation_rad"] < MIN_ELEVATION_RAD:
        reasons.append("obstacle within %.1f deg of the sensor plane" % np.rad2deg(MIN_ELEVATION_RAD))
    if not converged:
        reasons.append("ML did not converge" if use != "absolute" else
                       f"ML cost above {ABS_INCONSISTENT_COST:.0e} (inconsistent with the reported variances)")
    if mirror is not None and mirror.ambiguous:
        reasons.append("mirror image through the formation plane has posterior probability %.3g "
                       "(covariance covers both)" % mirror.mirror_probability)
    elif flags.get("mirror_ambiguous") and mirror is None:
        degenerate = True
        reasons.append("planar formation without a prior: mirror sign chosen arbitrarily")
    status = "degenerate" if degenerate else ("ambiguous" if mirror is not None and mirror.ambiguous else "ok")
    est = ObstacleEstimate(time_s=t, position_enu_m=pos, velocity_enu_mps=vel, covariance=cov,
                           status=status, method=mname, n_sensors=p)
    extra = {}
    if mirror is not None:
        extra = dict(mirror_probability=mirror.mirror_probability, mirror_state=mirror.mirror_state)
    diag = FusionDiagnostics(method=mname, n_sensors=p, status=status, fim_condition=cond,
                             eps_p_m=float(np.sqrt(cov[0, 0] + cov[1, 1] + cov[2, 2])),
                             eps_v_mps=float(np.sqrt(cov[3, 3] + cov[4, 4] + cov[5, 5])),
                             iterations=int(iters), reason="; ".join(reasons), model=model, **flags, **extra)
    return est, diag
