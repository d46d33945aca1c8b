"""Path-following errors and rewards of AWPF and its reference algorithms (pure functions).

All positions are ENU metres, velocities ENU m/s. Functions accept scalars or
arrays and broadcast; they raise ValueError on NaN or negative errors.

Variants (paper Section VI-A, Fig. 8-9):

* ``awpf``      eq. (19) with the adaptive weights of eq. (64)-(65).
* ``fwpf-d``    distance only, fixed weight 1: ``R = -e_d`` (FWPF-d-S and FWPF-d-F).
* ``fwpf-dv``   fixed weights ``w1 = 0.05, w2 = 0.95`` (FWPF-dv-S).
* ``fwpf-d-f``  formation training: ``-mean_i e_d,i`` minus the formation error
  (mean over UAV pairs of | r_ij - r_ij* |, r_ij* the pair distance of the VFTs);
  the paper only says "formation error in the reward", the pair-distance form and
  its weight 1 are Skyweave's choice.
"""

from __future__ import annotations

import numpy as np

#: e_d threshold of eq. (64)-(65) and of the chase -> following switch (Section VI-A), m.
FOLLOWING_THRESHOLD_M: float = 3.0
#: Constant 40 m in eq. (64)-(65).
AWPF_DISTANCE_CONST_M: float = 40.0
#: Following-phase weights of eq. (64)-(65), and the fixed weights of FWPF-dv-S.
W1_FOLLOWING: float = 0.05
W2_FOLLOWING: float = 0.95
#: Weight of the formation error in the FWPF-d-F reward (Skyweave's choice, see module doc).
FORMATION_ERROR_WEIGHT: float = 1.0

VARIANTS: tuple[str, ...] = ("awpf", "fwpf-d", "fwpf-dv", "fwpf-d-f")


def _check_err(name: str, e) -> np.ndarray:
    a = np.asarray(e, dtype=np.float64)
    if np.any(~np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {e!r}")
    if np.any(a < 0):
        raise ValueError(f"{name} is a norm and must be >= 0, got {e!r}")
    return a


def distance_error(vft_enu_m, uav_enu_m) -> np.ndarray:
    """Eq. (13): ``e_d = || u_ie - u_i ||``, m. Inputs ``[..., 3]`` ENU m; output ``[...]``."""
    a = np.asarray(vft_enu_m, dtype=np.float64)
    b = np.asarray(uav_enu_m, dtype=np.float64)
    if a.shape[-1] != 3 or b.shape[-1] != 3:
        raise ValueError(f"distance_error: last axis must be 3, got {a.shape} and {b.shape}")
    return np.linalg.norm(a - b, axis=-1)


def velocity_error(leader_vel_enu_mps, uav_vel_enu_mps) -> np.ndarray:
    """Eq. (14): ``e_v = || p_l_dot - u_i_dot ||`` against the virtual LEADER's velocity, m/s."""
    a = np.asarray(leader_vel_enu_mps, dtype=np.float64)
    b = np.asarray(uav_vel_enu_mps, dtype=np.float64)
    if a.shape[-1] != 3 or b.shape[-1] != 3:
        raise ValueError(f"velocity_error: last axis must be 3, got {a.shape} and {b.shape}")
    return np.linalg.norm(a - b, axis=-1)


def awpf_weights(e_d_m) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (64)-(65): adaptive weights ``(w1, w2)`` of the AWPF reward.

    ``w1 = 0.05, w2 = 0.95`` if ``e_d <= 3 m``; otherwise ``w1 = e_d/(e_d+40)``,
    ``w2 = 40/(e_d+40)``. ``w1 + w2 = 1`` and ``w2 ~ 1/e_d`` for large errors (eq. 19).
    Note the printed weights jump at 3 m (w2: 0.93 -> 0.95); implemented as printed.
    """
    e = _check_err("e_d_m", e_d_m)
    far = e > FOLLOWING_THRESHOLD_M
    w1 = np.where(far, e / (e + AWPF_DISTANCE_CONST_M), W1_FOLLOWING)
    w2 = np.where(far, AWPF_DISTANCE_CONST_M / (e + AWPF_DISTANCE_CONST_M), W2_FOLLOWING)
    return w1, w2


def reward_awpf(e_d_m, e_v_mps) -> np.ndarray:
    """Eq. (19) with eq. (64)-(65): ``R = -w1(e_d) e_d - w2(e_d) e_v`` (mixed units m and m/s, as printed)."""
    e_d = _check_err("e_d_m", e_d_m)
    e_v = _check_err("e_v_mps", e_v_mps)
    w1, w2 = awpf_weights(e_d)
    return -w1 * e_d - w2 * e_v


def reward_fwpf_d(e_d_m) -> np.ndarray:
    """FWPF-d (Section VI-A): distance error only with a fixed weight: ``R = -e_d``."""
    return -_check_err("e_d_m", e_d_m)


def reward_fwpf_dv(e_d_m, e_v_mps) -> np.ndarray:
    """FWPF-dv-S (Section VI-A): eq. (19) with the weights fixed at ``w1 = 0.05, w2 = 0.95``."""
    e_d = _check_err("e_d_m", e_d_m)
    e_v = _check_err("e_v_mps", e_v_mps)
    return -W1_FOLLOWING * e_d - W2_FOLLOWING * e_v


def formation_error(uav_enu_m, vft_enu_m) -> float:
    """Mean over UAV pairs of ``| r_ij - r_ij* |`` (m): ``r_ij`` eq. (15) pair distance, ``r_ij*`` of the VFTs.

    Inputs ``[P, 3]`` ENU m, ``P >= 2``.
    """
    u = np.asarray(uav_enu_m, dtype=np.float64)
    v = np.asarray(vft_enu_m, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 3 or u.shape != v.shape or u.shape[0] < 2:
        raise ValueError(f"formation_error: need two [P>=2, 3] arrays, got {u.shape} and {v.shape}")
    iu, ju = np.triu_indices(u.shape[0], k=1)
    r = np.linalg.norm(u[iu] - u[ju], axis=-1)
    r_star = np.linalg.norm(v[iu] - v[ju], axis=-1)
    return float(np.mean(np.abs(r - r_star)))


def reward_fwpf_d_f(e_d_m, uav_enu_m, vft_enu_m) -> float:
    """FWPF-d-F: ``R = -mean_i e_d,i - FORMATION_ERROR_WEIGHT * formation_error`` (see module doc)."""
    e = _check_err("e_d_m", e_d_m)
    return float(-np.mean(e) - FORMATION_ERROR_WEIGHT * formation_error(uav_enu_m, vft_enu_m))


def reward(variant: str, e_d_m, e_v_mps) -> np.ndarray:
    """Single-UAV reward of ``variant`` in ``awpf``, ``fwpf-d``, ``fwpf-dv`` (per-UAV part of ``fwpf-d-f``)."""
    if variant == "awpf":
        return reward_awpf(e_d_m, e_v_mps)
    if variant in ("fwpf-d", "fwpf-d-f"):
        return reward_fwpf_d(e_d_m)
    if variant == "fwpf-dv":
        return reward_fwpf_dv(e_d_m, e_v_mps)
    raise ValueError(f"unknown reward variant {variant!r}; expected one of {VARIANTS}")
