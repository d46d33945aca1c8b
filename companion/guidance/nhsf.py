"""Per-UAV guidance of one cycle: online avoidance trigger (Section IV-E) and N-HSF (eq. 63).

Pure functions, vectorised over UAVs (``[P, 3]`` ENU, m and m/s).

Paper vs Skyweave (the defaults are Skyweave's; ``trigger="paper"``,
``obstacle_feedforward=False``, ``projection="paper"`` give the literal setting)
--------------------------------------------------------------------------
* Trigger. The paper triggers avoidance when the sampled distance ``r_i < r_s``.
  With a 1 s cycle and closing speeds up to ~100 m/s a UAV can cross the whole
  5 m safety sphere between two samples, so Skyweave's ``trigger="predictive"``
  also triggers when the closest approach of the relative motion during the
  coming cycle (UAV on its candidate velocity, obstacle on its estimated
  velocity) is below ``r_s``. The safety radius is inflated by
  ``margin_sigma`` standard deviations of the estimated obstacle position.
* Going around. Outside the safety sphere the null-space projection of a
  relative velocity that points at the obstacle leaves almost nothing (the UAV
  stalls behind the obstacle while its VFT runs away: measured in the paper
  scenario, 83 m following error). With ``projection="toward"`` a UAV that is
  outside the sphere but predicted to enter it has its relative velocity
  projected onto the nearest tangent of the sphere (the edge of the collision
  cone): the smallest change of the relative velocity that keeps the straight
  relative path outside the sphere (a pure projection, like the NSB one, onto
  the cone instead of the plane); inside the sphere eq. (61) pushes it out and
  the closing component is removed.
* Moving obstacle. The paper's projector ``I - r_hat r_hat^T`` acts on the
  absolute velocity, which keeps ``r_i`` constant only for a static obstacle.
  ``obstacle_feedforward=True`` projects the velocity RELATIVE to the estimated
  obstacle velocity (the feed-forward term of the time-varying task
  ``sigma = |u - s(t)|``, ``sigma_dot = r_hat^T (u_dot - s_dot)``), so the
  range cannot close whatever the obstacle does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.guidance.avoidance import avoidance_velocity, obstacle_direction
from companion.guidance.reach import keep_speed, path_closest_approach, predict_path


@dataclass(frozen=True)
class ReachModel:
    """How fast the vehicle answers a velocity command (see :mod:`companion.guidance.reach`).

    ``response_s`` first-order time constant (s), ``max_accel_mps2`` acceleration limit (m/s^2),
    ``delay_s`` dead time before it starts (s), ``min_speed_mps`` the lowest speed it can fly (m/s),
    ``max_climb_mps`` / ``max_sink_mps`` its vertical speed limits (m/s, >= 0).
    """

    response_s: float
    max_accel_mps2: float
    delay_s: float
    min_speed_mps: float
    max_climb_mps: float = math.inf
    max_sink_mps: float = math.inf


@dataclass(frozen=True)
class AvoidanceResult:
    """N-HSF output for one obstacle: fused velocity ``[P, 3]``, trigger flags ``[P]``,
    the avoidance term ``k1 v1`` ``[P, 3]`` and the predicted closest approach ``[P]`` (m)."""

    velocity_enu_mps: np.ndarray
    triggered: np.ndarray
    v1_enu_mps: np.ndarray
    predicted_min_distance_m: np.ndarray


def closest_approach(rel_pos_m, rel_vel_mps, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of linear relative motion ``d(tau) = d0 + w tau``, ``tau in [0, horizon_s]``.

    ``rel_pos_m`` ``d0`` and ``rel_vel_mps`` ``w`` are ``[..., 3]``. Returns ``(distance [...] m,
    tau [...] s)``. Exact for straight-line motion of both bodies within the interval.
    """
    d0 = np.asarray(rel_pos_m, dtype=np.float64)
    w = np.asarray(rel_vel_mps, dtype=np.float64)
    ww = np.einsum("...i,...i->...", w, w)
    tau = np.where(ww > 1e-12, -np.einsum("...i,...i->...", d0, w) / np.maximum(ww, 1e-12), 0.0)
    tau = np.clip(tau, 0.0, horizon_s)
    return np.linalg.norm(d0 + w * tau[..., None], axis=-1), tau


def cone_edge(rel_pos_m, rel_vel_mps, radius_m: float, side_ref_mps=None) -> np.ndarray:
    """Relative velocity projected onto the nearest tangent of the sphere of ``radius_m`` (``[P, 3]``).

    ``rel_pos_m`` = UAV - obstacle (``|d| > radius_m``), ``rel_vel_mps`` the relative velocity ``w``.
    The tangent ``e`` lies in the plane of ``-d`` and ``w`` (for ``w`` exactly along ``-d``: the
    horizontal left of it, or north if ``d`` is vertical); the result is ``(w . e) e``, the closest
    point of the cone's surface to ``w``. A ``w`` already outside the cone is returned unchanged.
    ``side_ref_mps`` (``[P, 3]``, optional): choose the tangent on the side of this relative velocity
    instead of ``w``'s (the envelope-aware avoidance passes the vehicle's *actual* relative velocity,
    so the side it is already turning to is kept and the command does not flip sides between cycles).
    """
    d = np.asarray(rel_pos_m, dtype=np.float64)
    w = np.asarray(rel_vel_mps, dtype=np.float64)
    r = np.linalg.norm(d, axis=1)
    dh = -d / r[:, None]                                   # toward the obstacle
    wa = np.einsum("pi,pi->p", w, dh)
    ref = w if side_ref_mps is None else np.asarray(side_ref_mps, dtype=np.float64).reshape(w.shape)
    perp = ref - np.einsum("pi,pi->p", ref, dh)[:, None] * dh
    pn = np.linalg.norm(perp, axis=1)
    alt = np.cross(np.array([0.0, 0.0, 1.0]), dh)
    altn = np.linalg.norm(alt, axis=1)
    alt = np.where(altn[:, None] > 1e-9, alt / np.maximum(altn, 1e-12)[:, None], np.array([0.0, 1.0, 0.0]))
    nh = np.where(pn[:, None] > 1e-9 * np.maximum(np.linalg.norm(ref, axis=1), 1e-12)[:, None],
                  perp / np.maximum(pn, 1e-12)[:, None], alt)
    sin_a = np.clip(radius_m / np.maximum(r, 1e-12), 0.0, 1.0)
    cos_a = np.sqrt(1.0 - sin_a**2)
    e = cos_a[:, None] * dh + sin_a[:, None] * nh
    speed = np.linalg.norm(w, axis=1)
    inside_cone = (wa > 0) & (wa / np.maximum(speed, 1e-12) > cos_a)
    along = np.maximum(np.einsum("pi,pi->p", w, e), 0.0)
    return np.where(inside_cone[:, None], along[:, None] * e, w)


def nhsf_step(v_path_enu_mps, v_sense_enu_mps, uav_pos_enu_m, obstacle_pos_enu_m, obstacle_vel_enu_mps, *,
              safety_radius_m: float, gain_per_s: float, dt_s: float, k1: float = 1.0, k2: float = 1.0,
              projection: str = "toward", trigger: str = "predictive",
              obstacle_feedforward: bool = True, horizon_s: float | None = None,
              vel_enu_mps=None, reach: ReachModel | None = None) -> AvoidanceResult:
    """Eq. (61)-(63) for one obstacle with the options of the module docstring.

    ``v_path_enu_mps`` is v3 (AWPF), ``v_sense_enu_mps`` v2 (VFEO, zero rows where inactive),
    obstacle position/velocity the MUAV's (predicted) estimate, ``[3]``. For triggered UAVs::

        s_dot_ff = s_dot if obstacle_feedforward else 0
        w        = k2 v2 + v3 - s_dot_ff                      (relative candidate velocity)
        w'       = w - r_hat (r_hat^T w)          projection="paper"  (eq. 63's I - J1^+ J1)
                   w - r_hat min(r_hat^T w, 0)    projection="toward" (only a closing component)
        v        = s_dot_ff + w' + k1 v1,  v1 = r_hat lambda_1 (r_s - r_i)^+      (eq. 61)

    ``horizon_s`` (default ``dt_s``) is the look-ahead of the predictive trigger: a longer one
    starts the deflection earlier and smaller. Untriggered UAVs get ``k2 v2 + v3``. Raises ``ValueError`` on bad shapes / options.

    ``reach`` (with ``vel_enu_mps``, the vehicles' current velocities ``[P, 3]``): envelope-aware
    (Skyweave). The predictive trigger then uses the closest approach of the path the vehicle can
    actually fly toward its candidate command (:func:`companion.guidance.reach.predict_path`: its
    current velocity, a response time, an acceleration limit and a dead time) instead of the straight
    line on the command; the cone-edge tangent is taken on the side of the vehicle's actual relative
    velocity in the horizontal plane (no side flips; a fixed wing turns far faster than it climbs);
    a triggered command is not slower than ``reach.min_speed_mps`` and its vertical speed is within
    the climb / sink limits; the
    look-ahead is at least what the aircraft needs to move one safety radius sideways
    (``delay + response + sqrt(2 r_s / a_max)``).
    """
    if projection not in ("paper", "toward"):
        raise ValueError(f"projection must be 'paper' or 'toward', got {projection!r}")
    if trigger not in ("paper", "predictive"):
        raise ValueError(f"trigger must be 'paper' or 'predictive', got {trigger!r}")
    v3 = np.asarray(v_path_enu_mps, dtype=np.float64).reshape(-1, 3)
    v2 = np.asarray(v_sense_enu_mps, dtype=np.float64).reshape(-1, 3)
    u = np.asarray(uav_pos_enu_m, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(obstacle_pos_enu_m, dtype=np.float64).reshape(3)
    sd = np.asarray(obstacle_vel_enu_mps, dtype=np.float64).reshape(3)
    if v3.shape != u.shape or v2.shape != u.shape:
        raise ValueError(f"velocity shapes {v3.shape}, {v2.shape} must match positions {u.shape}")
    if not (np.all(np.isfinite(v3)) and np.all(np.isfinite(v2)) and np.all(np.isfinite(sd))):
        raise ValueError("velocities must be finite")
    base = k2 * v2 + v3
    r_hat, r = obstacle_direction(u, s[None, :])
    ff = sd if obstacle_feedforward else np.zeros(3)
    w = base - ff
    horizon = dt_s if horizon_s is None else max(horizon_s, dt_s)
    vel = None
    if reach is not None:
        if vel_enu_mps is None:
            raise ValueError("reach needs vel_enu_mps (the vehicles' current velocities)")
        vel = np.asarray(vel_enu_mps, dtype=np.float64).reshape(-1, 3)
        if vel.shape != u.shape or not np.all(np.isfinite(vel)):
            raise ValueError(f"vel_enu_mps must be finite with shape {u.shape}")
        # look at least as far ahead as the aircraft needs to leave the sphere: dead time, response
        # time and the time to move one safety radius sideways at its acceleration limit
        horizon = max(horizon, reach.delay_s + reach.response_s
                      + float(np.sqrt(2.0 * safety_radius_m / reach.max_accel_mps2)))
        path = predict_path(u, vel, base, horizon_s=horizon, response_s=reach.response_s,
                            max_accel_mps2=reach.max_accel_mps2, delay_s=reach.delay_s,
                            climb_limits_mps=(reach.max_sink_mps, reach.max_climb_mps))
        dmin, _ = path_closest_approach(path, s, sd)
    else:
        dmin, _ = closest_approach(u - s, base - sd, horizon)
    inside = r < safety_radius_m
    triggered = inside | (dmin < safety_radius_m) if trigger == "predictive" else inside
    radial = np.einsum("pi,pi->p", r_hat, w)
    remove = radial if projection == "paper" else np.minimum(radial, 0.0)
    w_proj = w - r_hat * remove[:, None]
    if projection == "toward":
        outside = (~inside) & triggered
        if np.any(outside):
            # the side the aircraft already moves to, in the horizontal plane: a fixed wing turns
            # far faster than it climbs (its vertical speed is bounded by the climb / sink rates)
            side = None if vel is None else (vel - ff) * np.array([1.0, 1.0, 0.0])
            w_proj = np.where(outside[:, None], cone_edge(u - s, w, safety_radius_m, side_ref_mps=side), w_proj)
    v1, _ = avoidance_velocity(u, s[None, :], safety_radius_m, gain_per_s)
    fused = ff + w_proj + k1 * v1
    if reach is not None:
        fused = keep_speed(fused, reach.min_speed_mps)
        fused[:, 2] = np.clip(fused[:, 2], -reach.max_sink_mps, reach.max_climb_mps)
    v = np.where(triggered[:, None], fused, base)
    return AvoidanceResult(velocity_enu_mps=v, triggered=triggered, v1_enu_mps=k1 * v1 * triggered[:, None],
                           predicted_min_distance_m=dmin)


def deconflict(v_cmd_enu_mps, uav_pos_enu_m, *, r_min_m: float, horizon_s: float,
               passes: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Keep eq. (15) ``|u_i - u_j| >= r_min`` over the coming ``horizon_s`` (Skyweave addition).

    The paper enforces (15) only on the VFTs (VFEO constraint 57d), not while UAVs avoid an
    obstacle or jump to VFEO positions. For each pair whose straight-line relative motion comes
    closer than ``r_min_m`` within the horizon, the relative velocity is projected onto the edge of
    the collision cone (:func:`cone_edge`) and the change is shared equally by the two UAVs
    (inside ``r_min`` the closing component is removed instead). ``passes`` sweeps over all pairs.
    Returns ``(v [P, 3], involved [P] bool)``.
    """
    v = np.array(v_cmd_enu_mps, dtype=np.float64).reshape(-1, 3)
    u = np.asarray(uav_pos_enu_m, dtype=np.float64).reshape(-1, 3)
    P = u.shape[0]
    involved = np.zeros(P, dtype=bool)
    for _ in range(passes):
        changed = False
        for i in range(P):
            for j in range(i + 1, P):
                d = u[i] - u[j]
                w = v[i] - v[j]
                r = float(np.linalg.norm(d))
                if r < 1e-9:
                    continue
                dmin, _ = closest_approach(d[None], w[None], horizon_s)
                if dmin[0] >= r_min_m:
                    continue
                if r > r_min_m:
                    w2 = cone_edge(d[None], w[None], r_min_m)[0]
                else:
                    rh = d / r
                    w2 = w - rh * min(float(rh @ w), 0.0)
                dw = w2 - w
                v[i] += 0.5 * dw
                v[j] -= 0.5 * dw
                involved[i] = involved[j] = True
                changed = True
        if not changed:
            break
    return v, involved
