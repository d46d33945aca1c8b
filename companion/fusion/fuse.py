"""Record-level fusion of one cycle: :func:`fuse_reports` (both models, the mirror check, the
status), with the report-to-array helpers. The estimators live in :mod:`companion.fusion.twls_lean`
(TWLS, eq. 40-47), :mod:`companion.fusion.ml` and :mod:`companion.fusion.models` (absolute model)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from companion.fusion.absolute import (MIN_SENSORS_ABSOLUTE, absolute_fix_covariance, difference_fix_covariance,
                                       sensor_cov_array)
from companion.fusion.gauss_newton import GN_STEP_TOL, gauss_newton
from companion.fusion.lean_model import LeanModel
from companion.fusion.mirror import prior_mahalanobis
from companion.fusion.ml import ml_fix
from companion.fusion.models import (ABS_INCONSISTENT_COST, FUSION_MODELS, MIRROR_CHECK_FLATNESS, absolute_fix,
                                     difference_polish, difference_whitening, mirror_check, plane_frame)
from companion.fusion.obstacle import POS, VEL
from companion.fusion.twls_common import (DUPLICATE_TOL_M, MAX_FIM_CONDITION, MAX_RANGE_M, MIN_ELEVATION_RAD,
                                          MIN_SENSORS_ML, MIN_SENSORS_TWLS, ML_POLISH_SIGMA_TOL, ML_POLISH_STEPS,
                                          PLANAR_TOL)
from companion.fusion.twls_lean import _whiten_q, crlb_single, twls_single
from companion.records import FusionDiagnostics, ObstacleEstimate, RangeDopplerReport

#: Squared Mahalanobis distance (6 dof) between a fix and its prior (covariances added) above which the
#: fix is 'degenerate': chi-square(6) tail probability 1e-9 (a consistent prior and fix never reach it).
PRIOR_INCONSISTENT_CHI2 = 53.3


# ----------------------------------------------------------------------------------------
# record-level API
# ----------------------------------------------------------------------------------------
def _report_arrays(reports: Sequence[RangeDopplerReport], reference_id: int | None = None):
    """``(ids, U [P,3], Ud [P,3], ranges [P], rates [P], range_var [P], rate_var [P])``, the
    reference (MUAV) first; validates the records."""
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
    return tuple(r.uav_id for r in reps), U, Ud, rng_m, rate, rv, vv


def reports_to_arrays(reports: Sequence[RangeDopplerReport], reference_id: int | None = None):
    """Reports -> ``(ids, U [P,3], Ud [P,3], range_diff [P-1], rate_diff [P-1], range_var [P],
    rate_var [P])`` with the reference (MUAV) first (eq. 40-41)."""
    ids, U, Ud, rng_m, rate, rv, vv = _report_arrays(reports, reference_id)
    return ids, U, Ud, rng_m[1:] - rng_m[0], rate[1:] - rate[0], rv, vv


def reports_to_absolute(reports: Sequence[RangeDopplerReport], reference_id: int | None = None):
    """Reports -> ``(ids, U [P,3], Ud [P,3], ranges [P], rates [P], range_var [P], rate_var [P])``,
    the reference (MUAV) first, absolute ranges (m) and range rates (m/s) (absolute model)."""
    return _report_arrays(reports, reference_id)


def _prior_arrays(prior: ObstacleEstimate | None):
    """``(state [6], covariance [6, 6])`` of a usable prior, else ``(None, None)``."""
    if prior is None or not np.isfinite(prior.state).all():
        return None, None
    cov = np.asarray(prior.covariance)
    return prior.state, (cov if np.isfinite(cov).all() else None)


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
    _check_model_method(model, method)
    ids, U, Ud, rng_m, rate, rv, vv = _report_arrays(reports, reference_id)
    p = len(ids)
    if sensor_pos_cov is not None and np.ndim(sensor_pos_cov) > 0:
        order = {r.uav_id: k for k, r in enumerate(reports)}
        sensor_pos_cov = np.asarray(sensor_pos_cov, dtype=np.float64)
        if sensor_pos_cov.shape[:1] == (p,):
            sensor_pos_cov = sensor_pos_cov[[order[i] for i in ids]]
    t = float(reports[0].time_s if len(reports) == 1 else sorted(r.time_s for r in reports)[len(reports) // 2]) \
        if time_s is None else float(time_s)
    return fuse_arrays(U, Ud, rng_m, rate, rv, vv, prior, time_s=t, method=method, model=model,
                       sensor_pos_cov=sensor_pos_cov)


def _check_model_method(model: str, method: str) -> None:
    if model not in FUSION_MODELS:
        raise ValueError(f"model must be one of {'/'.join(FUSION_MODELS)}, got {model!r}")
    if method not in ("auto", "twls", "ml"):
        raise ValueError(f"method must be auto/twls/ml, got {method!r}")
    if model == "absolute" and method != "auto":
        raise ValueError(f"method {method!r} is a difference-model method; the absolute model takes 'auto'")


def fuse_arrays(U, Ud, rng_m, rate, rv, vv, prior: ObstacleEstimate | None = None, *, time_s: float,
                method: str = "auto", model: str = "difference",
                sensor_pos_cov=None) -> tuple[ObstacleEstimate, FusionDiagnostics]:
    """:func:`fuse_reports` on arrays, the reference (MUAV) first: ``U``/``Ud`` ``[P, 3]`` (ENU m, m/s),
    absolute ranges ``rng_m``, rates ``rate``, their variances ``rv``/``vv`` ``[P]``, ``time_s`` the
    fix's time, ``sensor_pos_cov`` in this order. Same result as :func:`fuse_reports` on the same
    records; the records' checks are the caller's (finite values, ranges >= 0, variances > 0, one row
    per UAV): the label-free association calls it on the already validated scan arrays."""
    _check_model_method(model, method)
    rdf, rrf = rng_m[1:] - rng_m[0], rate[1:] - rate[0]
    p = U.shape[0]
    sig = sensor_cov_array(sensor_pos_cov, p)
    t = float(time_s)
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
    chol = z = tw_frame = lean = None
    iters = 0
    converged = True
    if use == "absolute":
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
            lean = fx.get("lean")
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
        tw_frame, chol, tw_q = flags.pop("frame", None), flags.pop("whiten", None), flags.pop("q_matrix", None)
        lean = flags.pop("lean", None)
        if sig is not None:
            chol = lean = None
        elif chol is None and tw_q is not None:
            chol = _whiten_q(tw_q)
            lean = LeanModel("difference", U, Ud, np.concatenate([rdf, rrf]), chol)
        mname = "twls-planar" if flags["planar"] else "twls-full"
    else:
        with np.errstate(all="ignore"):
            state, iters, converged, _ = ml_fix(U, Ud, rdf, rrf, rv, vv, prior.state, validate=False)
        pos, vel = state[POS], state[VEL]
        mname = "ml"
    if use != "absolute" and sig is not None and np.isfinite(pos).all() and np.isfinite(vel).all():
        with np.errstate(all="ignore"):
            try:
                st, _, chol = difference_polish(np.concatenate([pos, vel]), U, Ud, rdf, rrf, rv, vv, sig)
                pos, vel = st[POS], st[VEL]
            except np.linalg.LinAlgError:
                chol = None
    elif use == "twls" and lean is not None and np.isfinite(pos).all() and np.isfinite(vel).all():
        # ML polish: Gauss-Newton on eq. (49) from the TWLS fix (TWLS is efficient only at small noise)
        with np.errstate(all="ignore"):
            try:
                st, _ = gauss_newton(np.concatenate([pos, vel]), lean.residual, lean.jacobian, ML_POLISH_STEPS,
                                     U[0], step_tol=GN_STEP_TOL, sigma_tol=ML_POLISH_SIGMA_TOL)
                pos, vel = st[POS], st[VEL]
            except np.linalg.LinAlgError:
                pass
    finite = bool(np.isfinite(pos).all() and np.isfinite(vel).all()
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
                cov, cond = crlb_single(pos, vel, U, Ud, rv, vv, whiten=chol, lean=lean)
        except np.linalg.LinAlgError:
            cov, cond = np.where(np.eye(6, dtype=bool), np.inf, 0.0), float("inf")
    elev = flags.get("elevation_rad")
    if use == "absolute" or elev is None:
        frame = plane_frame(U)[0] if use != "absolute" or fx is None else frame
        rel = pos - U[0]
        rn = float(np.linalg.norm(rel))
        elev = float(np.arcsin(min(abs(float(frame[2] @ rel)) / rn, 1.0))) if rn > 0 else 0.0
        flags["elevation_rad"] = elev
    degenerate = (not finite or cond > MAX_FIM_CONDITION or not np.isfinite(cov).all() or not converged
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
                    frame = plane_frame(U)[0] if tw_frame is None else tw_frame
                mirror = mirror_check("absolute" if use == "absolute" else "difference",
                                      np.concatenate([pos, vel]), cov, U, Ud, z, chol, rv, vv, sig, frame,
                                      prior_state, prior_cov, lean=lean)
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
    if not degenerate and prior_state is not None and prior_cov is not None:
        # a fix the predicted track rules out beyond any chance (e.g. an ML step into the far field
        # of a planar formation at low SNR) is not reported as 'ok'
        m_prior = prior_mahalanobis(np.concatenate([pos, vel]), cov, prior_state, prior_cov)
        if m_prior > PRIOR_INCONSISTENT_CHI2:
            degenerate = True
            reasons.append(f"fix {m_prior:.3g} (Mahalanobis^2) from the prior, above {PRIOR_INCONSISTENT_CHI2:.0f}")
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
