"""Virtual following targets (VFTs) on the formation circle, eq. (10)-(12).

UAV ``i`` of a ``P``-UAV formation flies to

    u_ie = p_l + r_f [cos(theta_0 + beta_i), sin(theta_0 + beta_i), 0]      (10)-(12)

where ``p_l`` is the virtual leader (ENU, m), ``r_f`` the formation radius (m)
and ``theta_0`` the orientation of the formation:

* ``orientation="paper"``: ``theta_0 = arctan(y_l / x_l)`` as printed in
  eq. (10)-(11), evaluated with the quadrant-safe ``arctan2(y_l, x_l)``.
  Deviation: the printed ``arctan(y_l/x_l)`` is undefined at ``x_l = 0`` and
  differs by ``pi`` from ``arctan2`` for ``x_l < 0`` (which only relabels the
  UAVs); ``arctan2`` is continuous in both. At ``p_l = 0`` the angle is 0.
* ``orientation="heading"``: ``theta_0`` is the leader's track angle
  ``arctan2(v_y, v_x)`` (from east, counter-clockwise), so the pattern is fixed
  in the leader's body-horizontal frame and does not spin when the leader
  flies around the ENU origin.

``beta_i`` are uniform (``2 pi i / P``) by default (Section II-B) or arbitrary
(for example from VFEO, eq. (58)).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from companion.records import FormationTargets

ORIENTATIONS = ("paper", "heading")


def uniform_angles(n_uavs: int) -> np.ndarray:
    """Uniform formation angles ``beta_i = 2 pi i / P``: ``[P] float64``, rad."""
    if int(n_uavs) != n_uavs or n_uavs < 1:
        raise ValueError(f"n_uavs must be a positive integer, got {n_uavs!r}")
    return 2.0 * np.pi * np.arange(int(n_uavs), dtype=np.float64) / float(n_uavs)


def orientation_angle(leader_position_enu_m, leader_velocity_enu_mps=None,
                      orientation: str = "paper") -> float:
    """Formation orientation ``theta_0`` of eq. (10)-(11), rad.

    ``paper``: ``arctan2(y_l, x_l)`` (quadrant-safe form of the printed
    ``arctan(y_l/x_l)``). ``heading``: ``arctan2(v_y, v_x)`` of the leader's
    ENU velocity (needs a non-zero horizontal velocity).
    """
    p = _vec(leader_position_enu_m, "leader_position_enu_m")
    if orientation == "paper":
        return float(np.arctan2(p[1], p[0]))
    if orientation == "heading":
        if leader_velocity_enu_mps is None:
            raise ValueError("orientation='heading' needs leader_velocity_enu_mps")
        v = _vec(leader_velocity_enu_mps, "leader_velocity_enu_mps")
        if np.hypot(v[0], v[1]) <= 1e-9:
            raise ValueError("orientation='heading' needs a non-zero horizontal leader velocity")
        return float(np.arctan2(v[1], v[0]))
    raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")


def vft_positions(leader_position_enu_m, radius_m: float, angles_rad,
                  theta0_rad: float = 0.0) -> np.ndarray:
    """Eq. (10)-(12): VFT positions ``[P, 3] float64``, m, ENU.

    ``angles_rad`` (``[P]``, rad) are the ``beta_i``; the absolute angle on the
    circle is ``theta0_rad + beta_i``. All VFTs are at the leader's altitude (12).
    """
    p = _vec(leader_position_enu_m, "leader_position_enu_m")
    r = float(radius_m)
    if not np.isfinite(r) or r <= 0.0:
        raise ValueError(f"radius_m must be finite and > 0, got {radius_m!r}")
    b = np.asarray(angles_rad, dtype=np.float64)
    if b.ndim != 1 or b.size < 1:
        raise ValueError(f"angles_rad must have shape (P,), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError("angles_rad must be finite")
    if not np.isfinite(theta0_rad):
        raise ValueError(f"theta0_rad must be finite, got {theta0_rad!r}")
    th = theta0_rad + b
    out = np.empty((b.size, 3))
    out[:, 0] = p[0] + r * np.cos(th)
    out[:, 1] = p[1] + r * np.sin(th)
    out[:, 2] = p[2]
    return out


def formation_targets(time_s: float, uav_ids: Sequence[int], leader_position_enu_m,
                      leader_velocity_enu_mps, radius_m: float, angles_rad=None,
                      orientation: str = "paper", reason: str = "uniform") -> FormationTargets:
    """VFTs (eq. 10-12) as a :class:`FormationTargets` record.

    ``angles_rad``: ``[P]`` beta_i relative to the orientation ``theta_0``
    (uniform when ``None``). ``angles_rad`` of the record are these beta_i.
    """
    ids = tuple(int(i) for i in uav_ids)
    beta = uniform_angles(len(ids)) if angles_rad is None else np.asarray(angles_rad, dtype=np.float64)
    if beta.shape != (len(ids),):
        raise ValueError(f"angles_rad must have shape ({len(ids)},), got {beta.shape}")
    th0 = orientation_angle(leader_position_enu_m, leader_velocity_enu_mps, orientation)
    targets = vft_positions(leader_position_enu_m, radius_m, beta, th0)
    return FormationTargets(time_s=time_s, uav_ids=ids, targets_enu_m=targets, angles_rad=beta,
                            leader_position_enu_m=leader_position_enu_m,
                            leader_velocity_enu_mps=leader_velocity_enu_mps,
                            radius_m=radius_m, reason=reason)


def _vec(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a
