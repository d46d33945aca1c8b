"""Online obstacle avoidance (eq. 61-62) and N-HSF null-space fusion (eq. 63).

All vectors are ENU; positions in m, velocities in m/s. Functions are
vectorised over UAVs: ``[P, 3]`` inputs give ``[P, 3]`` outputs; a single
``[3]`` vector is accepted too.

Paper vs Skyweave
-----------------
* eq. (61)-(63) are implemented as printed (``projection="paper"``): while a UAV
  is inside the safety radius ``r_s`` the path-following velocity is projected
  onto the null space of the avoidance task, ``I - r_hat r_hat^T``, which removes
  its radial component whether it points toward or away from the obstacle.
* ``projection="toward"`` (Skyweave's option, a common refinement of the NSB
  method) removes only a radial component that closes on the obstacle, so a
  path-following command that already leads away is not slowed down. Both keep
  the obstacle-direction guarantee the paper relies on: the fused velocity never
  has a component toward the obstacle beyond what the avoidance term allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _as_points(name: str, a) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape [3] or [P, 3], got {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def obstacle_direction(uav_pos_enu_m, obstacle_pos_enu_m) -> tuple[np.ndarray, np.ndarray]:
    """Unit vector from obstacle to UAV ``r_hat = (u_i - s)/r_i`` and range ``r_i``.

    Returns ``([P, 3] unit vectors, [P] m)``. ``J_1 = r_hat^T`` is the Jacobian
    of the avoidance task ``sigma = ||u_i - s||`` (eq. 62); its pseudo-inverse is
    ``r_hat`` because ``J_1 J_1^T = 1``. Raises ``ValueError`` if a UAV sits on
    the obstacle centre (direction undefined).
    """
    u = _as_points("uav_pos_enu_m", uav_pos_enu_m)
    s = _as_points("obstacle_pos_enu_m", obstacle_pos_enu_m)
    if s.shape[0] not in (1, u.shape[0]):
        raise ValueError(f"obstacle_pos_enu_m must have 1 or {u.shape[0]} rows, got {s.shape[0]}")
    d = u - s
    r = np.linalg.norm(d, axis=1)
    if np.any(r < 1e-9):
        raise ValueError("a UAV position coincides with the obstacle centre: avoidance direction undefined")
    return d / r[:, None], r


def avoidance_velocity(uav_pos_enu_m, obstacle_pos_enu_m, safety_radius_m: float,
                       gain_per_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Avoidance subtask velocity, eq. (61): ``v_1 = r_hat * lambda_1 * (r_s - r_i)``.

    Returns ``(v1 [P, 3] m/s, active [P] bool)``; ``v1`` is zero where the task
    is inactive (``r_i >= r_s``), so the output is continuous at the boundary.
    ``gain_per_s`` is lambda_1 (1/s).
    """
    if not (np.isfinite(safety_radius_m) and safety_radius_m > 0):
        raise ValueError(f"safety_radius_m must be finite and > 0, got {safety_radius_m}")
    if not (np.isfinite(gain_per_s) and gain_per_s >= 0):
        raise ValueError(f"gain_per_s must be finite and >= 0, got {gain_per_s}")
    r_hat, r = obstacle_direction(uav_pos_enu_m, obstacle_pos_enu_m)
    active = r < safety_radius_m
    mag = np.where(active, gain_per_s * (safety_radius_m - r), 0.0)
    return r_hat * mag[:, None], active


def null_space_projector(r_hat: np.ndarray) -> np.ndarray:
    """``I - J_1^+ J_1 = I - r_hat r_hat^T`` (eq. 63), ``[P, 3, 3]``.

    Idempotent and symmetric; it annihilates ``r_hat``.
    """
    rh = _as_points("r_hat", r_hat)
    n = np.linalg.norm(rh, axis=1)
    if np.any(np.abs(n - 1.0) > 1e-6):
        raise ValueError("r_hat rows must be unit vectors")
    return np.eye(3)[None, :, :] - rh[:, :, None] * rh[:, None, :]


@dataclass(frozen=True)
class FusedVelocity:
    """Output of :func:`nhsf_fuse` (eq. 63)."""

    velocity_enu_mps: np.ndarray  # [P, 3]
    avoidance_active: np.ndarray  # [P] bool
    v1_enu_mps: np.ndarray  # [P, 3] avoidance term (already weighted by k1)


def nhsf_fuse(v_path_enu_mps, uav_pos_enu_m, obstacle_pos_enu_m, *, safety_radius_m: float,
              gain_per_s: float, v_sense_enu_mps=None, k1: float = 1.0, k2: float = 1.0,
              projection: str = "paper") -> FusedVelocity:
    """N-HSF, eq. (63): ``v = k1 v1 + k2 v2 + (I - J1^+ J1) v3``.

    ``v_path_enu_mps`` is v3 (AWPF), ``v_sense_enu_mps`` is v2 (VFEO; zero when
    None; in Skyweave the sensing task acts through the VFTs, so v2 is usually
    zero here, as the paper notes). The projection is applied only to UAVs whose
    avoidance task is active. ``projection`` is ``"paper"`` (full null-space
    projection) or ``"toward"`` (remove only a closing radial component).
    """
    if projection not in ("paper", "toward"):
        raise ValueError(f"projection must be 'paper' or 'toward', got {projection!r}")
    v3 = _as_points("v_path_enu_mps", v_path_enu_mps)
    u = _as_points("uav_pos_enu_m", uav_pos_enu_m)
    if v3.shape != u.shape:
        raise ValueError(f"v_path_enu_mps shape {v3.shape} must match uav_pos_enu_m shape {u.shape}")
    v2 = np.zeros_like(v3) if v_sense_enu_mps is None else _as_points("v_sense_enu_mps", v_sense_enu_mps)
    if v2.shape != v3.shape:
        raise ValueError(f"v_sense_enu_mps shape {v2.shape} must match {v3.shape}")
    v1, active = avoidance_velocity(u, obstacle_pos_enu_m, safety_radius_m, gain_per_s)
    r_hat, _ = obstacle_direction(u, obstacle_pos_enu_m)
    radial = np.einsum("pi,pi->p", r_hat, v3)
    if projection == "paper":
        remove = radial
    else:  # remove only a component that closes on the obstacle (radial < 0)
        remove = np.minimum(radial, 0.0)
    projected = v3 - r_hat * remove[:, None]
    v3_eff = np.where(active[:, None], projected, v3)
    v = k1 * v1 + k2 * v2 + v3_eff
    return FusedVelocity(velocity_enu_mps=v, avoidance_active=active, v1_enu_mps=k1 * v1)


def acceleration_command(v_next_enu_mps, v_now_enu_mps, dt_s: float) -> np.ndarray:
    """Control acceleration ``alpha_i(k) = (v(k+1) - v(k)) / dt`` (Section V), ``[P, 3]`` m/s^2."""
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
    a = _as_points("v_next_enu_mps", v_next_enu_mps)
    b = _as_points("v_now_enu_mps", v_now_enu_mps)
    if a.shape != b.shape:
        raise ValueError(f"velocity shapes differ: {a.shape} vs {b.shape}")
    return (a - b) / dt_s
