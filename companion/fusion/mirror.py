"""Honest mirror ambiguity of (near-)planar formations.

For sensors in one plane flying a common velocity, an obstacle state and its reflection through
the sensor plane give identical ranges and range rates (both the paper's differences, eq. 40-41,
and the absolute model): the data cannot tell them apart, and for a nearly planar formation only
weakly. Skyweave (deviation: the paper does not treat it) evaluates both hypotheses:

* ``x1`` = the fix, ``x2`` = its reflection refined by Gauss-Newton on the same ML cost;
* score ``S_k = c_k + m_k``: ``c_k`` the whitened ML cost (``-2 log`` likelihood + const) and
  ``m_k = (x_k - x_p)^T (P_p + C_k)^-1 (x_k - x_p)`` the Mahalanobis distance to the prior
  ``N(x_p, P_p)`` (the predicted track; 0 without one);
* posterior probability of the less likely one ``w = 1 / (1 + exp(|S_2 - S_1| / 2))``
  (equal prior weights; the log-determinants of the two CRLBs are equal by the symmetry and dropped).

The more likely hypothesis is reported. When ``w > MIRROR_AMBIGUOUS_PROB`` and the two are
distinct (``d^T C_1^-1 d > MIRROR_DISTINCT_SIGMA^2``, ``d = x2 - x1``), the fix is ``ambiguous``: its
covariance is ``C_1 + C_2 + d d^T`` (covers both: the other hypothesis lies within one sigma along
``d`` and its own error ``C_2``, whose orientation is the reflection of ``C_1``, is included;
conservative, not consistent) and the other hypothesis travels in the diagnostics.
Otherwise the fix is ``ok`` with ``C_1`` of the chosen hypothesis: the chance that it is the wrong
one is at most ``MIRROR_AMBIGUOUS_PROB`` when the prior is consistent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from companion.fusion import _lapack as la
from companion.fusion.gauss_newton import GN_STEP_TOL, gauss_newton
from companion.fusion.obstacle import POS, VEL

#: Posterior probability of the other mirror hypothesis above which a fix is ``ambiguous``.
MIRROR_AMBIGUOUS_PROB: float = 1e-3
#: Hypotheses closer than this many sigma of the fix's own covariance are one fix (no ambiguity).
MIRROR_DISTINCT_SIGMA: float = 3.0
#: Gauss-Newton steps refining the reflected state on the ML cost.
MIRROR_GN_STEPS: int = 3


@dataclass(frozen=True)
class MirrorDecision:
    """Outcome of :func:`resolve_mirror` (``state`` ``[6]``, ``covariance`` ``[6, 6]``; m, m/s)."""

    state: np.ndarray            #: reported hypothesis
    covariance: np.ndarray       #: its CRLB, or ``C_1 + d d^T`` when ambiguous
    ambiguous: bool
    mirror_state: np.ndarray     #: the other hypothesis (refined reflection)
    mirror_probability: float    #: posterior probability of the other hypothesis
    swapped: bool                #: the reflection was more likely than the estimator's fix
    distinct: bool               #: the two hypotheses are more than MIRROR_DISTINCT_SIGMA apart


def reflect_state(state, plane_point, plane_velocity, normal) -> np.ndarray:
    """Reflection of ``[s; s_dot]`` through the plane ``n^T (x - c) = 0``; the velocity is reflected
    relative to the plane's velocity ``c_dot``: ``s' = s - 2 n n^T (s - c)``,
    ``s_dot' = s_dot - 2 n n^T (s_dot - c_dot)`` (``n`` unit, ENU)."""
    x = np.asarray(state, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    s = x[POS] - 2.0 * n * float(n @ (x[POS] - plane_point))
    v = x[VEL] - 2.0 * n * float(n @ (x[VEL] - plane_velocity))
    return np.concatenate([s, v])


def prior_mahalanobis(state, covariance, prior_state, prior_covariance) -> float:
    """``(x - x_p)^T (P_p + C)^-1 (x - x_p)`` (6-D, dimensionless); 0 when there is no finite prior."""
    if prior_state is None or prior_covariance is None:
        return 0.0
    S = np.asarray(prior_covariance, dtype=np.float64) + np.asarray(covariance, dtype=np.float64)
    if not (np.isfinite(S).all() and np.isfinite(prior_state).all()):
        return 0.0
    e = np.asarray(state, dtype=np.float64) - prior_state
    try:
        return float(e @ la.solve(S, e))
    except np.linalg.LinAlgError:
        return 0.0


def mirror_probability(score_1: float, score_2: float) -> float:
    """Posterior probability of the less likely hypothesis from the two scores ``S = -2 log p + const``:
    ``1 / (1 + exp(|S_2 - S_1| / 2))`` in ``[0, 0.5]``."""
    d = abs(float(score_2) - float(score_1))
    if not np.isfinite(d):
        return 0.0
    return float(1.0 / (1.0 + np.exp(min(d / 2.0, 700.0))))


def covering_covariance(covariance, difference) -> np.ndarray:
    """``C + d d^T``: a covariance around one hypothesis that contains the other (``d`` = other - this)
    within one sigma along ``d`` (Sherman-Morrison: ``d^T (C + d d^T)^-1 d < 1``)."""
    d = np.asarray(difference, dtype=np.float64)
    return np.asarray(covariance, dtype=np.float64) + (d[:, None] * d)


def gn_refine(state, model: Callable, jac: Callable, z, whiten, steps: int, anchor) -> tuple[np.ndarray, float]:
    """Gauss-Newton on ``|W (z - model(x))|^2`` (``W = L^-1``, ``whiten``) from ``state`` (trust region 10 % of the range to
    ``anchor``, step halving); returns ``(state [6], whitened cost)``. Unbatched."""
    return gauss_newton(state, lambda y: whiten @ (z - model(y)), lambda y: whiten @ jac(y), steps, anchor)


def resolve_mirror(state, covariance, cost, *, model: Callable, jac: Callable, z, whiten,
                   covariance_at: Callable, plane_point, plane_velocity, normal, anchor,
                   prior_state=None, prior_covariance=None,
                   ambiguous_prob: float = MIRROR_AMBIGUOUS_PROB,
                   distinct_sigma: float = MIRROR_DISTINCT_SIGMA, residual: Callable | None = None,
                   whitened_jacobian: Callable | None = None) -> MirrorDecision:
    """Evaluate the fix ``state`` (``[6]``, covariance ``[6, 6]``, ML cost ``cost``) against its mirror
    image through the sensor plane (``plane_point``/``plane_velocity`` ``[3]``, unit ``normal``).

    ``model(x) -> [M]`` and ``jac(x) -> [M, 6]`` are the measurement model and Jacobian, ``z`` ``[M]``
    the measurements, ``whiten`` = ``L^-1`` with ``L L^T`` their covariance, ``covariance_at(x)`` the
    CRLB ``[6, 6]`` at ``x``; ``prior_*`` the predicted track (``None``: no prior). ``residual`` /
    ``whitened_jacobian``: the same model already whitened (``W (z - model(x))``, ``W jac(x)``), a
    faster path for the refinement when the caller has it. See the module docstring for the rule."""
    x1 = np.asarray(state, dtype=np.float64)
    C1 = np.asarray(covariance, dtype=np.float64)
    x2 = reflect_state(x1, plane_point, plane_velocity, normal)
    m1 = prior_mahalanobis(x1, C1, prior_state, prior_covariance)
    # shortcuts (no Gauss-Newton): (a) the reflection lies within the fix's own uncertainty;
    # (b) the prior alone rules it out: S_2 - S_1 >= (m_2 - m_1) - c_1 since c_2 >= 0 (C_2 ~ C_1 here)
    d0 = x2 - x1
    try:
        sep0 = float(d0 @ la.solve(C1, d0)) if np.isfinite(C1).all() else 0.0
    except np.linalg.LinAlgError:
        sep0 = 0.0
    if sep0 <= (0.5 * distinct_sigma) ** 2:
        return MirrorDecision(x1, C1, False, x2, float("nan"), False, False)
    m2_0 = prior_mahalanobis(x2, C1, prior_state, prior_covariance)
    log_odds_min = 2.0 * np.log((1.0 - ambiguous_prob) / ambiguous_prob)
    if m2_0 - m1 - cost > 4.0 * log_odds_min:
        return MirrorDecision(x1, C1, False, x2, mirror_probability(0.0, m2_0 - m1 - cost), False, True)
    if residual is not None and whitened_jacobian is not None:
        x2, c2 = gauss_newton(x2, residual, whitened_jacobian, MIRROR_GN_STEPS, anchor, step_tol=GN_STEP_TOL)
    else:
        x2, c2 = gn_refine(x2, model, jac, z, whiten, MIRROR_GN_STEPS, anchor)
    C2 = covariance_at(x2) if np.isfinite(x2).all() else np.full((6, 6), np.inf)
    if not (np.isfinite(C2).all() and np.isfinite(c2)):
        return MirrorDecision(x1, C1, False, x2, 0.0, False, False)
    s1 = cost + m1
    s2 = c2 + prior_mahalanobis(x2, C2, prior_state, prior_covariance)
    swapped = s2 < s1
    if swapped:
        x1, x2, C1, C2 = x2, x1, C2, C1
    w = mirror_probability(s1, s2)
    d = x2 - x1
    try:
        sep2 = float(d @ la.solve(C1, d)) if np.isfinite(C1).all() else 0.0
    except np.linalg.LinAlgError:
        sep2 = 0.0
    distinct = sep2 > distinct_sigma ** 2
    ambiguous = bool(distinct and w > ambiguous_prob)
    cov = covering_covariance(C1 + C2, d) if ambiguous else C1
    return MirrorDecision(x1, cov, ambiguous, x2, w, bool(swapped), bool(distinct))
