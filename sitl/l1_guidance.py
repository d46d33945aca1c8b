"""Straight-leg lateral guidance of the SITL autopilot's AUTO mode (ArduPlane-like L1).

Pure functions, no pymavlink, no physics.

Park, Deyst & How, "A New Nonlinear Guidance Logic for Trajectory Tracking" (AIAA GNC
2004): the aircraft aims at a reference point on the desired track a distance ``L1``
ahead and commands the lateral acceleration ``a = K V^2 sin(eta) / L1``, ``eta`` the
angle from the ground velocity to the line of sight to that point. As in ArduPlane's
``AP_L1_Control``: ``L1 = damping * period * V / pi`` and ``K = 4 damping^2``
(NAVL1_PERIOD, NAVL1_DAMPING). The bank that gives ``a`` in a coordinated turn is
``atan(a / g)``.

Deviations from ArduPlane: the reference point is the point of the track ``L1`` ahead
of the aircraft (the track's projection when the cross-track error exceeds ``L1``),
not ArduPlane's blend of the cross-track and along-track angles; once past the leg's
end it aims at the end point itself. Altitude is the speed/height loop's job.
"""

from __future__ import annotations

import math

from companion.constants import GRAVITY_MPS2

#: ArduPlane defaults: NAVL1_PERIOD (s), NAVL1_DAMPING (-).
L1_PERIOD_S: float = 17.0
L1_DAMPING: float = 0.75
#: Below this ground speed (m/s) the velocity direction is not used (heading to the point).
MIN_GROUNDSPEED_MPS: float = 1.0


def _finite(name: str, v) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return f


def l1_reference_point(position_en_m: tuple[float, float], track_from_en_m: tuple[float, float],
                       track_to_en_m: tuple[float, float], l1_m: float) -> tuple[float, float]:
    """The point (E, N m) the aircraft aims at on the leg ``from -> to`` (ENU horizontal).

    The point of the infinite line through the leg that lies ``l1_m`` from the aircraft
    and ahead of its projection; the projection itself when the cross-track error exceeds
    ``l1_m``; ``to`` once that point lies beyond ``to`` (or for a zero-length leg).
    """
    px, py = position_en_m
    ax, ay = track_from_en_m
    bx, by = track_to_en_m
    dx, dy = bx - ax, by - ay
    length = math.hypot(dx, dy)
    if length < 1e-6:
        return bx, by
    ux, uy = dx / length, dy / length
    along = (px - ax) * ux + (py - ay) * uy
    cross = -(px - ax) * uy + (py - ay) * ux
    ahead = math.sqrt(l1_m * l1_m - cross * cross) if abs(cross) < l1_m else 0.0
    s = along + ahead
    if s >= length:
        return bx, by
    return ax + s * ux, ay + s * uy


def l1_roll_target(position_enu_m, velocity_enu_mps, track_from_en_m, track_to_en_m, *,
                   period_s: float = L1_PERIOD_S, damping: float = L1_DAMPING,
                   max_roll_rad: float = math.radians(45.0)) -> float:
    """Roll target (rad, aircraft convention: > 0 right wing down, a clockwise turn) to follow
    the leg ``track_from_en_m -> track_to_en_m`` (E, N m, the ENU frame of the positions).

    ``position_enu_m`` and ``velocity_enu_mps`` are ``[3]`` (m, m/s, ENU); only E and N are
    used. ``roll = -atan(4 damping^2 V^2 sin(eta) / (L1 g))`` with ``L1 = damping period V / pi``,
    ``eta`` the counter-clockwise angle (ENU) from the ground track to the line of sight to
    :func:`l1_reference_point`, clipped to +-90 deg (a point behind gives a full turn), and
    the result clipped to ``+-max_roll_rad``.
    """
    px, py = _finite("position_e", position_enu_m[0]), _finite("position_n", position_enu_m[1])
    vx, vy = _finite("velocity_e", velocity_enu_mps[0]), _finite("velocity_n", velocity_enu_mps[1])
    if not (period_s > 0 and damping > 0 and max_roll_rad > 0):
        raise ValueError("period_s, damping and max_roll_rad must be > 0")
    v = math.hypot(vx, vy)
    if v < MIN_GROUNDSPEED_MPS:
        return 0.0
    l1 = damping * period_s * v / math.pi
    rx, ry = l1_reference_point((px, py), (float(track_from_en_m[0]), float(track_from_en_m[1])),
                                (float(track_to_en_m[0]), float(track_to_en_m[1])), l1)
    los = math.atan2(ry - py, rx - px)
    chi = math.atan2(vy, vx)
    eta = (los - chi + math.pi) % (2 * math.pi) - math.pi
    eta = max(-math.pi / 2, min(math.pi / 2, eta))
    accel = 4.0 * damping * damping * v * v * math.sin(eta) / l1
    roll = -math.atan(accel / GRAVITY_MPS2)
    return max(-max_roll_rad, min(max_roll_rad, roll))
