"""Formation CRLB for obstacle sensing, eq. (48)-(57).

Measurements (eq. 40-41, reference sensor = index 0 = the MUAV):
``r_rv = [r_21 .. r_P1, rdot_21 .. rdot_P1]`` (``2P-2``), range differences in m
and range-rate differences in m/s, with covariance ``Q`` of eq. (54)-(55).
Parameter: the obstacle state ``[s; s_dot]`` (``[6]``, m, m/s, ENU).

Deviation from the printed text: eq. (48) lists the UAV states in the parameter
vector ``gamma`` but the Jacobian of eq. (51) and the read-out of eq. (56)-(57)
are those of ``[s; s_dot]`` only (UAV states known from GPS/INS); this module
uses ``gamma = [s; s_dot]``, which is what eq. (51)-(57) compute.

Array conventions: every function accepts a leading batch shape ``...``;
``sensor_pos`` ``[..., P, 3]`` (m, ENU), ``sensor_vel`` ``[..., P, 3]`` (m/s),
``obstacle_pos``/``obstacle_vel`` ``[..., 3]``, variances ``[..., P]``.

Input checks: :func:`fim` (hence :func:`crlb`, :func:`formation_bound`,
:func:`predicted_eps_p`, which returns ``inf`` for ``P < 4`` instead) and :func:`crlb_absolute` validate their inputs with
:func:`check_geometry` and raise ``ValueError``: non-finite values, wrong shapes,
non-positive variances, a sensor on the obstacle, and too few UAVs (the ``2P-2``
differences need ``P >= 4`` for the 6 unknowns, the ``2P`` absolute measurements
``P >= 3``; fewer gave finite round-off garbage such as 5.7e13 m^2). The building
blocks (:func:`ranges_and_rates`, :func:`measurement_model`, :func:`q_block`,
:func:`q_matrix`, :func:`q_block_inverse`, :func:`q_inverse`, :func:`jacobian`,
:func:`safe_inverse`, :func:`eps_p`, :func:`eps_v`, :func:`normalized_condition`)
and the VFEO inner-loop :func:`trace_crlb_p_and_grad` do NOT validate (hot
paths; their callers do).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.fusion.obstacle import predict_state, POS, VEL


#: Fewest UAVs for a full-rank FIM: difference model (2P-2 >= 6) and absolute model (2P >= 6).
MIN_UAVS_DIFFERENCE: int = 4
MIN_UAVS_ABSOLUTE: int = 3


def check_geometry(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2,
                   rate_var_m2ps2, *, min_uavs: int = MIN_UAVS_DIFFERENCE):
    """Validate the inputs of the bound functions; return them as float64 arrays.

    Raises ``ValueError`` naming the argument: non-finite values, ``sensor_pos`` /
    ``sensor_vel`` not ``[..., P, 3]`` of one shape, obstacle not ``[..., 3]``,
    variances not broadcastable to ``[..., P]`` or not ``> 0``, fewer than
    ``min_uavs`` UAVs, or a sensor within 1e-9 m of the obstacle (range 0: the
    unit vectors of eq. (52) are undefined).
    """
    names = ("obstacle_pos", "obstacle_vel", "sensor_pos", "sensor_vel", "range_var_m2",
             "rate_var_m2ps2")
    arrs = []
    for name, x in zip(names, (obstacle_pos, obstacle_vel, sensor_pos, sensor_vel,
                               range_var_m2, rate_var_m2ps2)):
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a real array, got {type(x).__name__}") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite (found NaN or inf)")
        arrs.append(a)
    op, ov, sp, sv, rv, vv = arrs
    if sp.ndim < 2 or sp.shape[-1] != 3:
        raise ValueError(f"sensor_pos must have shape [..., P, 3], got {sp.shape}")
    if sv.shape != sp.shape:
        raise ValueError(f"sensor_vel must have the shape of sensor_pos {sp.shape}, got {sv.shape}")
    p = sp.shape[-2]
    if p < min_uavs:
        raise ValueError(f"sensor_pos has {p} UAVs; this bound needs at least {min_uavs} "
                         "(fewer make the FIM singular)")
    for name, a in (("obstacle_pos", op), ("obstacle_vel", ov)):
        if a.ndim < 1 or a.shape[-1] != 3:
            raise ValueError(f"{name} must have shape [..., 3], got {a.shape}")
    for name, a in (("range_var_m2", rv), ("rate_var_m2ps2", vv)):
        if a.ndim < 1 or a.shape[-1] != p:
            raise ValueError(f"{name} must have shape [..., {p}] (one per UAV), got {a.shape}")
        if np.any(a <= 0.0):
            raise ValueError(f"{name} must be > 0")
    d = op[..., None, :] - sp
    if np.any(np.einsum("...k,...k->...", d, d) < 1e-18):
        raise ValueError("sensor_pos: a sensor sits on the obstacle (range 0)")
    return op, ov, sp, sv, rv, vv


# ----------------------------------------------------------------------------------------
# measurement model, eq. (40)-(41)
# ----------------------------------------------------------------------------------------
def ranges_and_rates(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel):
    """Per-sensor range ``r_i = |s - u_i|`` (m) and range rate (m/s), ``[..., P]`` each."""
    d = np.asarray(obstacle_pos)[..., None, :] - sensor_pos
    w = np.asarray(obstacle_vel)[..., None, :] - sensor_vel
    r = np.sqrt(np.einsum("...k,...k->...", d, d))
    rd = np.einsum("...k,...k->...", d, w) / r
    return r, rd


def measurement_model(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel) -> np.ndarray:
    """Eq. (40)-(41) noise-free ``r_rv^o``: ``[..., 2P-2]`` = [range diffs (m); rate diffs (m/s)]."""
    r, rd = ranges_and_rates(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
    return np.concatenate([r[..., 1:] - r[..., :1], rd[..., 1:] - rd[..., :1]], axis=-1)


# ----------------------------------------------------------------------------------------
# covariance of the differenced measurements, eq. (54)-(55)
# ----------------------------------------------------------------------------------------
def q_block(var) -> np.ndarray:
    """Eq. (55) ``Q_Lambda = sigma_1^2 1 1^T + diag(sigma_2^2 .. sigma_P^2)``: ``[..., P-1, P-1]``."""
    v = np.asarray(var, dtype=np.float64)
    pm1 = v.shape[-1] - 1
    q = np.broadcast_to(v[..., :1, None], v.shape[:-1] + (pm1, pm1)).copy()
    idx = np.arange(pm1)
    q[..., idx, idx] += v[..., 1:]
    return q


def q_matrix(range_var_m2, rate_var_m2ps2) -> np.ndarray:
    """Eq. (54) ``Q = diag(Q_r, Q_v)``: ``[..., 2P-2, 2P-2]`` (m^2 and m^2/s^2 blocks)."""
    qr = q_block(range_var_m2)
    qv = q_block(rate_var_m2ps2)
    pm1 = qr.shape[-1]
    out = np.zeros(qr.shape[:-2] + (2 * pm1, 2 * pm1))
    out[..., :pm1, :pm1] = qr
    out[..., pm1:, pm1:] = qv
    return out


def q_block_inverse(var) -> np.ndarray:
    """Closed-form inverse of eq. (55) (Sherman-Morrison): ``[..., P-1, P-1]``."""
    v = np.asarray(var, dtype=np.float64)
    dinv = 1.0 / v[..., 1:]
    s1 = v[..., :1]
    denom = 1.0 + s1 * dinv.sum(axis=-1, keepdims=True)
    out = -(s1 / denom)[..., None] * dinv[..., :, None] * dinv[..., None, :]
    idx = np.arange(dinv.shape[-1])
    out[..., idx, idx] += dinv
    return out


# ----------------------------------------------------------------------------------------
# Jacobian, eq. (51)-(53)
# ----------------------------------------------------------------------------------------
def _unit_terms(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel):
    d = np.asarray(obstacle_pos)[..., None, :] - sensor_pos          # s - u_i
    w = np.asarray(obstacle_vel)[..., None, :] - sensor_vel          # s_dot - u_dot_i
    r = np.sqrt(np.einsum("...k,...k->...", d, d))[..., None]
    dw = np.einsum("...k,...k->...", d, w)[..., None]
    a = d / r                                                        # (s - u_i)/r_i
    b = w / r - dw * d / r**3                                        # (s_dot-u_dot_i)/r_i - rdot_i (s-u_i)/r_i^2
    return d, w, r, dw, a, b


def jacobian(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel) -> np.ndarray:
    """Eq. (51)-(53): ``d r_rv^o / d [s; s_dot]`` = ``[[A, 0], [B, A]]``, ``[..., 2P-2, 6]``.

    Evaluated at the given obstacle state (the paper evaluates at measured ranges;
    here at the estimate, which is what a fusion node has).
    """
    _, _, _, _, a, b = _unit_terms(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
    A = a[..., 1:, :] - a[..., :1, :]
    B = b[..., 1:, :] - b[..., :1, :]
    pm1 = A.shape[-2]
    D = np.zeros(A.shape[:-2] + (2 * pm1, 6))
    D[..., :pm1, POS] = A
    D[..., pm1:, POS] = B
    D[..., pm1:, VEL] = A
    return D


# ----------------------------------------------------------------------------------------
# FIM and CRLB, eq. (50), (48), (56)-(57)
# ----------------------------------------------------------------------------------------
def fim(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2) -> np.ndarray:
    """Eq. (50) ``J = D^T Q^-1 D``: ``[..., 6, 6]`` (units 1/m^2, 1/(m m/s), 1/(m/s)^2).

    Inputs validated by :func:`check_geometry` (``P >= 4``; ``ValueError``)."""
    return fim_unchecked(*check_geometry(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel,
                                         range_var_m2, rate_var_m2ps2))


def fim_unchecked(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2,
                  rate_var_m2ps2) -> np.ndarray:
    """:func:`fim` without input checks (inner loops such as the TWLS Gauss-Newton steps,
    whose iterates may be NaN on rows that the caller masks out)."""
    D = jacobian(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
    pm1 = D.shape[-2] // 2
    qri = q_block_inverse(range_var_m2)
    qvi = q_block_inverse(rate_var_m2ps2)
    A = D[..., :pm1, POS]
    B = D[..., pm1:, POS]
    mT = np.swapaxes
    qvA = qvi @ A
    F = np.empty(D.shape[:-2] + (6, 6))
    F[..., POS, POS] = mT(A, -1, -2) @ qri @ A + mT(B, -1, -2) @ qvi @ B
    F[..., POS, VEL] = mT(B, -1, -2) @ qvA
    F[..., VEL, POS] = mT(F[..., POS, VEL], -1, -2)
    F[..., VEL, VEL] = mT(A, -1, -2) @ qvA
    return F


def crlb(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2) -> np.ndarray:
    """Eq. (48) ``CRLB_PV = J^-1``: ``[..., 6, 6]`` (m^2, m^2/s, m^2/s^2 blocks).

    Singular FIMs (rank loss, e.g. collinear sensors) give ``inf`` on the diagonal
    instead of raising; invalid inputs and ``P < 4`` raise ``ValueError`` (:func:`fim`).
    """
    F = fim(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2)
    return safe_inverse(F)


def safe_inverse(F: np.ndarray) -> np.ndarray:
    """Batched inverse of symmetric PSD ``[..., n, n]`` matrices; singular ones -> ``inf`` diagonal."""
    out = np.empty_like(F)
    flat = F.reshape((-1,) + F.shape[-2:])
    oflat = out.reshape(flat.shape)
    try:
        oflat[...] = np.linalg.inv(flat)
        bad = ~np.all(np.isfinite(oflat), axis=(-2, -1))
    except np.linalg.LinAlgError:
        bad = np.ones(flat.shape[0], dtype=bool)
        for i in range(flat.shape[0]):
            try:
                oflat[i] = np.linalg.inv(flat[i])
                bad[i] = not np.all(np.isfinite(oflat[i]))
            except np.linalg.LinAlgError:
                pass
    # also flag numerically singular ones (negative diagonal from round-off)
    diag = np.diagonal(oflat, axis1=-2, axis2=-1)
    bad |= np.any(diag <= 0.0, axis=-1)
    if np.any(bad):
        n = F.shape[-1]
        oflat[bad] = np.where(np.eye(n, dtype=bool), np.inf, 0.0)
    return out


def eps_p(crlb_pv: np.ndarray) -> np.ndarray:
    """Eq. (56) ``eps_P = sqrt(tr CRLB_PV[1:3, 1:3])`` (m), shape ``[...]``."""
    c = np.asarray(crlb_pv)
    return np.sqrt(np.trace(c[..., POS, POS], axis1=-2, axis2=-1))


def eps_v(crlb_pv: np.ndarray) -> np.ndarray:
    """Eq. (57) ``eps_V = sqrt(tr CRLB_PV[4:6, 4:6])`` (m/s), shape ``[...]``."""
    c = np.asarray(crlb_pv)
    return np.sqrt(np.trace(c[..., VEL, VEL], axis1=-2, axis2=-1))


def normalized_condition(F: np.ndarray) -> np.ndarray:
    """Condition number of the FIM after unit-diagonal scaling (scale free), ``[...]``; inf if singular."""
    d = np.sqrt(np.clip(np.diagonal(F, axis1=-2, axis2=-1), 1e-300, None))
    Fn = F / d[..., :, None] / d[..., None, :]
    ev = np.linalg.eigvalsh(Fn)
    lo = ev[..., 0]
    with np.errstate(divide="ignore"):
        return np.where(lo > 0, ev[..., -1] / np.where(lo > 0, lo, 1.0), np.inf)


@dataclass(frozen=True)
class FormationBound:
    """CRLB of a formation for one obstacle state (eq. 48, 56, 57)."""

    crlb_pv: np.ndarray      #: [6, 6]
    eps_p_m: float           #: eq. (56)
    eps_v_mps: float         #: eq. (57)


def formation_bound(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2,
                    rate_var_m2ps2) -> FormationBound:
    """CRLB, eps_P and eps_V of one formation (unbatched convenience wrapper)."""
    c = crlb(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2)
    return FormationBound(crlb_pv=c, eps_p_m=float(eps_p(c)), eps_v_mps=float(eps_v(c)))


def predicted_eps_p(obstacle_state, dt_s: float, planned_pos, planned_vel, range_var_m2,
                    rate_var_m2ps2) -> np.ndarray:
    """eps_P at k+1 (Section IV-B): obstacle propagated with eq. (17), UAVs at their planned
    positions/velocities at k+1 (``[..., P, 3]``). Returns ``[...]`` m.

    Fewer than 4 UAVs (a formation that lost members) give ``inf`` (no bound: the
    planner's fail-safe reading), not an error; other invalid inputs raise."""
    if np.shape(planned_pos)[-2] < MIN_UAVS_DIFFERENCE:
        return np.full(np.shape(planned_pos)[:-2], np.inf)
    o = predict_state(obstacle_state, dt_s)
    c = crlb(o[..., POS], o[..., VEL], planned_pos, planned_vel, range_var_m2, rate_var_m2ps2)
    return eps_p(c)


# ----------------------------------------------------------------------------------------
# gradient of tr(CRLB_P) w.r.t. the sensor positions (VFEO)
# ----------------------------------------------------------------------------------------
def trace_crlb_p_and_grad(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2,
                          rate_var_m2ps2, *, weight=None):
    """``f = tr(CRLB_P)`` (m^2, ``[...]``) and ``df/d u`` (``[..., P, 3]``, m) at fixed velocities.

    Analytic: ``df = -2 <W D M, dD>`` with ``M = C E E^T C``, ``C = J^-1``, ``E`` the
    position selector, chained through ``a_i = (s-u_i)/r_i`` and
    ``b_i = (s_dot-u_dot_i)/r_i - rdot_i (s-u_i)/r_i^2`` of eq. (52)-(53).
    Variances are held fixed (they do not depend on the positions here).
    ``weight``: optional precomputed ``Q^-1`` ``[..., 2P-2, 2P-2]`` (speed).
    """
    d, w, r, dw, a, b = _unit_terms(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
    A = a[..., 1:, :] - a[..., :1, :]
    B = b[..., 1:, :] - b[..., :1, :]
    pm1 = A.shape[-2]
    if weight is None:
        weight = q_inverse(range_var_m2, rate_var_m2ps2)
    D = np.zeros(A.shape[:-2] + (2 * pm1, 6))
    D[..., :pm1, POS] = A
    D[..., pm1:, POS] = B
    D[..., pm1:, VEL] = A
    WD = weight @ D
    F = np.swapaxes(D, -1, -2) @ WD
    C = np.linalg.inv(F)
    f = np.trace(C[..., POS, POS], axis1=-2, axis2=-1)
    CE = C[..., :, POS]
    G = WD @ (CE @ np.swapaxes(CE, -1, -2))                          # W D M, [..., 2P-2, 6]
    ga = -2.0 * (G[..., :pm1, POS] + G[..., pm1:, VEL])              # df/dA rows
    gb = -2.0 * G[..., pm1:, POS]                                    # df/dB rows
    ga_full = np.concatenate([-ga.sum(axis=-2, keepdims=True), ga], axis=-2)
    gb_full = np.concatenate([-gb.sum(axis=-2, keepdims=True), gb], axis=-2)
    dag = (a * ga_full).sum(axis=-1, keepdims=True)
    wgb = (w * gb_full).sum(axis=-1, keepdims=True)
    dgb = (d * gb_full).sum(axis=-1, keepdims=True)
    # (da/dd)^T ga and (db/dd)^T gb; du = -dd
    ta = (ga_full - a * dag) / r
    r3 = r**3
    tb = (-d * wgb - w * dgb - dw * gb_full) / r3 + 3.0 * dw * d * dgb / (r3 * r * r)
    return f, -(ta + tb)


def q_inverse(range_var_m2, rate_var_m2ps2) -> np.ndarray:
    """``Q^-1`` of eq. (54) in closed form: ``[..., 2P-2, 2P-2]``."""
    qri = q_block_inverse(range_var_m2)
    qvi = q_block_inverse(rate_var_m2ps2)
    pm1 = qri.shape[-1]
    out = np.zeros(qri.shape[:-2] + (2 * pm1, 2 * pm1))
    out[..., :pm1, :pm1] = qri
    out[..., pm1:, pm1:] = qvi
    return out


# ----------------------------------------------------------------------------------------
# comparison only: the bound if the absolute ranges/range rates were fused
# ----------------------------------------------------------------------------------------
def crlb_absolute(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2, rate_var_m2ps2) -> np.ndarray:
    """CRLB ``[..., 6, 6]`` when every UAV's *absolute* range and range rate are fused
    (``2P`` measurements, independent, per-UAV variances) instead of the ``2P-2``
    differences of eq. (40)-(41). A monostatic ISAC radar measures absolute ranges,
    so this is the bound the paper's difference model gives away (docs/paper-vs-physics.md). Not used by the fusion. Inputs validated by
    :func:`check_geometry` with ``P >= 3`` (``ValueError``)."""
    (obstacle_pos, obstacle_vel, sensor_pos, sensor_vel, range_var_m2,
     rate_var_m2ps2) = check_geometry(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel,
                                      range_var_m2, rate_var_m2ps2, min_uavs=MIN_UAVS_ABSOLUTE)
    _, _, _, _, a, b = _unit_terms(obstacle_pos, obstacle_vel, sensor_pos, sensor_vel)
    wr = 1.0 / np.asarray(range_var_m2, dtype=np.float64)[..., :, None]
    wv = 1.0 / np.asarray(rate_var_m2ps2, dtype=np.float64)[..., :, None]
    mT = lambda x: np.swapaxes(x, -1, -2)  # noqa: E731
    F = np.empty(a.shape[:-2] + (6, 6))
    F[..., POS, POS] = mT(a) @ (wr * a) + mT(b) @ (wv * b)
    F[..., POS, VEL] = mT(b) @ (wv * a)
    F[..., VEL, POS] = mT(F[..., POS, VEL])
    F[..., VEL, VEL] = mT(a) @ (wv * a)
    return safe_inverse(F)
