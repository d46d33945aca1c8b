"""Glue of the two fusion models for :func:`companion.fusion.twls.fuse_reports`.

``difference``: the paper's eq. (40)-(47) (TWLS on the ``2P-2`` differences against the MUAV).
``absolute``: :mod:`companion.fusion.absolute` (the ``2P`` monostatic ranges and rates).
Both go through :func:`companion.fusion.mirror.resolve_mirror` when the formation is nearly
coplanar. Unbatched, one fusion cycle; inputs validated by the caller.
"""

from __future__ import annotations

import numpy as np

from companion.fusion import absolute as ab
from companion.fusion import formation_crlb as fc
from companion.fusion.lean_model import LeanModel
from companion.fusion.mirror import MirrorDecision, gn_refine, resolve_mirror
from companion.fusion.obstacle import POS, VEL

#: ``sensing.fusion_model`` values: the paper's differences (eq. 40-41) or absolute ranges/rates.
FUSION_MODELS: tuple[str, ...] = ("difference", "absolute")
#: Flatness (smallest / largest singular value of the sensor offsets) below which the mirror
#: hypothesis is evaluated (the same band as twls.DUAL_TOL: above it the reflection fits badly).
MIRROR_CHECK_FLATNESS: float = 0.3
#: Whitened cost (chi-square, 2P-6 dof) above which the absolute fix is retried from other starts.
ABS_RETRY_COST: float = 50.0
#: Whitened cost above which the absolute fix is inconsistent with its own noise model ('degenerate').
ABS_INCONSISTENT_COST: float = 1e3
#: Flatness below which the absolute model's closed-form start treats the formation as planar.
ABS_FULL_START_FLATNESS: float = 0.3
#: Gauss-Newton of the absolute fix also stops after an accepted step of at most this many standard
#: deviations (linearised covariance): quadratic convergence leaves an error far below it (issue 14 speed).
ABS_SIGMA_TOL: float = 1e-3


def plane_frame(sensor_pos) -> tuple[np.ndarray, float]:
    """``(R [3, 3], flatness)``: rows of ``R`` = axes of the best-fit plane of the offsets
    ``u_i - u_1`` (third = normal, pointing up, proper rotation); flatness = smallest / largest
    singular value (0 for ``P = 3``)."""
    U = np.asarray(sensor_pos, dtype=np.float64)
    key = (U.shape, U.tobytes())
    if _PLANE_CACHE and _PLANE_CACHE[0] == key:     # every track of one scan has the same sensors
        return _PLANE_CACHE[1].copy(), _PLANE_CACHE[2]
    X = U[1:] - U[0]
    _, S, R = np.linalg.svd(X, full_matrices=True)
    R = R.copy()
    if R[2, 2] < 0:
        R[2] = -R[2]
    if np.linalg.det(R) < 0:
        R[1] = -R[1]
    s3 = S[2] if S.size > 2 else 0.0
    flat = float(s3 / S[0]) if S[0] > 0 else 0.0
    _PLANE_CACHE[:] = [key, R.copy(), flat]
    return R, flat


#: plane_frame's last ``[key, R, flatness]`` (a pure function of the sensor positions; one entry).
_PLANE_CACHE: list = []


def _full_start(U, Ud, r, rdot, rv, vv):
    """Non-planar closed form: ``r_i^2 - |u_i|^2 = rho' - 2 u_i^T s`` solved for ``[s, rho']``
    (weighted LS), then the velocity as in :func:`companion.fusion.absolute.absolute_start`."""
    x = U - U[0]
    G = np.column_stack([-2.0 * x, np.ones(len(r))])
    h = r * r - (x * x).sum(1)
    w = 1.0 / np.sqrt(4.0 * r * r * rv)
    sol = ab.scaled_lstsq(G * w[:, None], h * w)
    s = U[0] + sol[:3]
    d = s - U
    rhs = r * rdot + (d * Ud).sum(1)
    wv = 1.0 / np.sqrt(r * r * vv)
    sdot = ab.scaled_lstsq(d * wv[:, None], rhs * wv)
    return np.concatenate([s, sdot])


def _closed_form_start(U, Ud, r, rdot, rv, vv, R, flat, side, pn):
    """The closed-form start of :func:`absolute_fix`: the full form for flatness >=
    ``ABS_FULL_START_FLATNESS`` (4+ UAVs), else the planar form on the mirror side ``side`` (normal
    offset ``pn`` from the prior, or 0), one fixed-point pass of the out-of-plane term when near-planar."""
    if flat >= ABS_FULL_START_FLATNESS and len(r) >= 4:
        return _full_start(U, Ud, r, rdot, rv, vv)
    x0 = ab.absolute_start(U, Ud, r, rdot, rv, vv, R, side, pn)
    if flat > 0.0:            # near-planar: the out-of-plane known term, one fixed-point pass
        x0 = ab.absolute_start(U, Ud, r, rdot, rv, vv, R, side, float(R[2] @ (x0[POS] - U[0])))
    return x0


def absolute_fix(U, Ud, r, rdot, rv, vv, prior_state=None, sensor_cov=None) -> dict:
    """Absolute-model fix: start from the prior (the predicted track) when it is finite, else the
    closed-form start (:func:`_closed_form_start`: planar form with the prior's mirror side, or the full
    form for flatness >= ``ABS_FULL_START_FLATNESS``); Gauss-Newton (:func:`absolute.absolute_wls`,
    also stopped at ``ABS_SIGMA_TOL``; compiled, :mod:`companion.fusion.gn_jit`); a final cost above
    ``ABS_RETRY_COST`` retries from the closed forms (both mirror sides), the best cost wins;
    CRLB at the fix. Returns ``state``, ``cost``, ``whiten`` (``L^-1`` of the measurement covariance),
    ``covariance``, ``condition``, ``frame``, ``flatness``, ``lean`` (the cycle's
    :class:`~companion.fusion.lean_model.LeanModel`, ``None`` with a navigation term)."""
    R, flat = plane_frame(U)
    has_prior = prior_state is not None and np.isfinite(prior_state).all()
    pn = float(R[2] @ (prior_state[POS] - U[0])) if has_prior else None
    side = 1.0 if pn is None or pn >= 0.0 else -1.0
    warm = has_prior
    if warm:                  # warm start: the predicted track (its basin; the closed forms are the retry)
        x0 = np.asarray(prior_state, dtype=np.float64)
    else:
        x0 = _closed_form_start(U, Ud, r, rdot, rv, vv, R, flat, side, pn)
    if not np.isfinite(x0).all() and has_prior:
        x0 = np.asarray(prior_state, dtype=np.float64)
    state, cost, C, lm = ab.absolute_wls_lean(U, Ud, r, rdot, rv, vv, x0, sensor_cov, sigma_tol=ABS_SIGMA_TOL)
    if not cost <= ABS_RETRY_COST:
        # a poor start (e.g. an obstacle close to a nearly coplanar formation): other starts, best cost wins
        starts = [_closed_form_start(U, Ud, r, rdot, rv, vv, R, flat, side, pn)] if warm else []
        starts.append(ab.absolute_start(U, Ud, r, rdot, rv, vv, R, -side, None))
        if len(r) >= 4:
            starts.append(_full_start(U, Ud, r, rdot, rv, vv))
        if has_prior and not warm:
            starts.append(np.asarray(prior_state, dtype=np.float64))
        for x1 in starts:
            if not np.isfinite(x1).all():
                continue
            st, c1, C1, lm1 = ab.absolute_wls_lean(U, Ud, r, rdot, rv, vv, x1, sensor_cov,
                                                   steps=2 * ab.ABSOLUTE_GN_STEPS)
            if np.isfinite(c1) and c1 < cost:
                state, cost, C, lm = st, c1, C1, lm1
    if sensor_cov is None:
        cov, cond = ab.inverse_or_inf(lm.information(state))
        W = lm.whiten
    else:
        cov, cond = ab.absolute_fix_covariance(state, U, Ud, rv, vv, sensor_cov)
        W = ab.whitening(C)
    return dict(state=state, cost=cost, whiten=W, covariance=cov, condition=cond,
                frame=R, flatness=flat, lean=lm if sensor_cov is None else None)


def difference_polish(state, U, Ud, rdf, rrf, rv, vv, sensor_cov, steps: int = 3):
    """ML steps on eq. (49) with the navigation term in ``Q`` (``T C T^T``, see
    :func:`absolute.difference_fix_covariance`); returns ``(state, cost, whiten)``."""
    W = difference_whitening(U, Ud, rv, vv, state, sensor_cov)
    z = np.concatenate([rdf, rrf])
    x, cost = gn_refine(state, lambda y: fc.measurement_model(y[POS], y[VEL], U, Ud),
                        lambda y: fc.jacobian(y[POS], y[VEL], U, Ud), z, W, steps, U[0])
    return x, cost, W


def difference_whitening(U, Ud, rv, vv, state=None, sensor_cov=None) -> np.ndarray:
    """``L^-1`` of eq. (54)-(55) ``Q = L L^T`` (plus the navigation term at ``state``)."""
    if sensor_cov is None:
        return ab.whitening(fc.q_matrix(rv, vv))
    T = ab.difference_matrix(U.shape[0])
    C = ab.absolute_covariance(state[POS], state[VEL], U, Ud, rv, vv, sensor_cov)
    return ab.whitening(T @ C @ T.T)


def mirror_check(model: str, state, covariance, U, Ud, z, whiten, rv, vv, sensor_cov, frame,
                 prior_state=None, prior_covariance=None, lean: LeanModel | None = None) -> MirrorDecision:
    """:func:`resolve_mirror` for ``model`` (``z`` = the model's measurements, ``whiten`` = ``L^-1`` of
    their covariance); the plane passes through the sensors' centroid and moves with their mean
    velocity; normal = ``frame[2]``. Evaluated with :class:`companion.fusion.lean_model.LeanModel`
    (``lean``: the cycle's, with this ``z`` and ``whiten``; built here when ``None``)."""
    lm = lean if lean is not None else LeanModel(model, U, Ud, z, whiten)
    if sensor_cov is None:
        def cov_at(y):
            return ab.inverse_or_inf(lm.information(y))[0]
    elif model == "absolute":
        def cov_at(y):
            return ab.absolute_fix_covariance(y, U, Ud, rv, vv, sensor_cov)[0]
    else:
        def cov_at(y):
            return ab.difference_fix_covariance(y, U, Ud, rv, vv, sensor_cov)[0]
    if model == "absolute":
        def h(y):
            return ab.absolute_model(y[POS], y[VEL], U, Ud)

        def jac(y):
            return ab.absolute_jacobian(y[POS], y[VEL], U, Ud)
    else:
        def h(y):
            return fc.measurement_model(y[POS], y[VEL], U, Ud)

        def jac(y):
            return fc.jacobian(y[POS], y[VEL], U, Ud)
    return resolve_mirror(state, covariance, lm.cost(state), model=h, jac=jac, z=z, whiten=whiten,
                          covariance_at=cov_at, plane_point=U.mean(axis=0), plane_velocity=Ud.mean(axis=0),
                          normal=frame[2], anchor=U[0], prior_state=prior_state, prior_covariance=prior_covariance,
                          residual=lm.residual, whitened_jacobian=lm.jacobian)
