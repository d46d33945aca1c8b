"""Obstacle dynamics, eq. (17)-(18): constant velocity driven by white acceleration.

State ``o = [s; s_dot]`` (``[6]`` float64, m and m/s, ENU, ordering
``[sx, sy, sz, vx, vy, vz]``). ``o(k) = Phi o(k-1) + Gamma v_k`` with
``v_k ~ N(0, Sigma_v)`` the perturbing acceleration (m/s^2, ``[3, 3]``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from companion.records import ObstacleEstimate

#: Named slices into the obstacle state ``[s; s_dot]``.
POS = slice(0, 3)
VEL = slice(3, 6)
STATE_DIM = 6


def _dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not np.isfinite(dt) or dt < 0.0:
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    return dt


def transition_matrix(dt_s: float) -> np.ndarray:
    """Eq. (18) ``Phi = [[I, dT I], [0, I]]``: ``[6, 6]`` float64 (dt in s)."""
    dt = _dt(dt_s)
    phi = np.eye(STATE_DIM)
    phi[POS, VEL] = dt * np.eye(3)
    return phi


def noise_gain(dt_s: float) -> np.ndarray:
    """Eq. (18) ``Gamma = [0.5 dT^2 I; dT I]``: ``[6, 3]`` float64."""
    dt = _dt(dt_s)
    return np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])


def accel_covariance(accel_var_m2ps4) -> np.ndarray:
    """``Sigma_v`` from a scalar, ``[3]`` diagonal or ``[3, 3]`` matrix (m^2/s^4)."""
    a = np.asarray(accel_var_m2ps4, dtype=np.float64)
    if a.ndim == 0:
        a = a * np.eye(3)
    elif a.shape == (3,):
        a = np.diag(a)
    if a.shape != (3, 3):
        raise ValueError(f"accel_var_m2ps4 must be scalar, (3,) or (3, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("accel_var_m2ps4 must be finite")
    if not np.allclose(a, a.T) or np.linalg.eigvalsh(a).min() < -1e-12:
        raise ValueError("accel_var_m2ps4 must be symmetric positive semi-definite")
    return a


def predict_state(state, dt_s: float) -> np.ndarray:
    """Noise-free eq. (17): ``Phi o``; ``state`` is ``[..., 6]``."""
    o = np.asarray(state, dtype=np.float64)
    if o.shape[-1] != STATE_DIM:
        raise ValueError(f"state must have last dimension 6, got {o.shape}")
    if not np.all(np.isfinite(o)):
        raise ValueError("state must be finite")
    return o @ transition_matrix(dt_s).T


def predict(state, covariance, dt_s: float, accel_var_m2ps4=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (17) prediction of mean and covariance.

    ``o' = Phi o``, ``P' = Phi P Phi^T + Gamma Sigma_v Gamma^T``. ``state`` ``[6]``,
    ``covariance`` ``[6, 6]`` (m, m/s); returns the pair.
    """
    o = np.asarray(state, dtype=np.float64)
    if o.shape != (STATE_DIM,):
        raise ValueError(f"state must have shape (6,), got {o.shape}")
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape != (STATE_DIM, STATE_DIM):
        raise ValueError(f"covariance must have shape (6, 6), got {c.shape}")
    if not np.all(np.isfinite(o)):
        raise ValueError("state must be finite")
    phi = transition_matrix(dt_s)
    gam = noise_gain(dt_s)
    if isinstance(accel_var_m2ps4, (int, float)) and not isinstance(accel_var_m2ps4, bool):
        sv = _scalar_accel_covariance(float(accel_var_m2ps4))     # validated once per value
    else:
        sv = accel_covariance(accel_var_m2ps4)
    return phi @ o, phi @ c @ phi.T + gam @ sv @ gam.T


@lru_cache(maxsize=64)
def _scalar_accel_covariance(accel_var_m2ps4: float) -> np.ndarray:
    """:func:`accel_covariance` of a scalar, cached (read-only): the per-track prediction's
    validation (``allclose`` + ``eigvalsh``) cost more than the prediction itself."""
    a = accel_covariance(accel_var_m2ps4)
    a.flags.writeable = False
    return a


def predict_estimate(estimate: ObstacleEstimate, time_s: float, accel_var_m2ps4=0.0) -> ObstacleEstimate:
    """Propagate an :class:`ObstacleEstimate` to ``time_s`` with eq. (17); status ``"predicted"``
    (``"ambiguous"`` stays ``"ambiguous"``: the prediction of a two-hypothesis fix is one too)."""
    dt = float(time_s) - estimate.time_s
    if dt < 0.0:
        raise ValueError(f"time_s {time_s} is before the estimate's time {estimate.time_s}")
    o, c = predict(estimate.state, estimate.covariance, dt, accel_var_m2ps4)
    return ObstacleEstimate(time_s=float(time_s), position_enu_m=o[POS], velocity_enu_mps=o[VEL],
                            covariance=c, status="ambiguous" if estimate.status == "ambiguous" else "predicted",
                            method=estimate.method,
                            n_sensors=estimate.n_sensors)
