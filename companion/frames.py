"""Frame conventions and the only place where ENU <-> NED conversions live.

Frames
------
* ``ENU``: local east-north-up, metres, the paper's inertial frame (Fig. 2):
  x east, y north, z up. All pure math in Skyweave works in ENU.
* ``NED``: local north-east-down, metres, the MAVLink / autopilot frame
  (LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED).
* Geodetic: WGS-84 latitude / longitude in degrees, altitude in metres above the
  ellipsoid (MAVLink GLOBAL_POSITION_INT uses mm and degE7).

Angles
------
* ``track_rad`` (chi, eq. 1-2): angle of the horizontal velocity measured from
  the ENU x axis (east) toward y (north), counter-clockwise, as in the paper.
* ``heading_ned_rad`` (psi, MAVLink yaw): from north toward east, clockwise.
  ``heading_ned = pi/2 - track``.
"""

from __future__ import annotations

import math

import numpy as np

from companion.constants import WGS84_A_M, WGS84_F

_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """ENU vector(s) ``[..., 3]`` -> NED vector(s) ``[..., 3]`` (same units)."""
    v = np.asarray(v_enu, dtype=np.float64)
    if v.shape[-1] != 3:
        raise ValueError(f"enu_to_ned: last axis must have length 3, got shape {v.shape}")
    return v @ _ENU_NED.T


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """NED vector(s) ``[..., 3]`` -> ENU vector(s) ``[..., 3]`` (the map is its own inverse)."""
    v = np.asarray(v_ned, dtype=np.float64)
    if v.shape[-1] != 3:
        raise ValueError(f"ned_to_enu: last axis must have length 3, got shape {v.shape}")
    return v @ _ENU_NED.T


def track_to_heading_ned(track_rad: float) -> float:
    """Paper track angle (from east, CCW) -> NED heading (from north, CW), rad in [0, 2pi)."""
    return (math.pi / 2.0 - track_rad) % (2.0 * math.pi)


def heading_ned_to_track(heading_ned_rad: float) -> float:
    """NED heading (from north, CW) -> paper track angle (from east, CCW), rad in (-pi, pi]."""
    t = (math.pi / 2.0 - heading_ned_rad) % (2.0 * math.pi)
    return t - 2.0 * math.pi if t > math.pi else t


def _radii(lat_rad: float) -> tuple[float, float]:
    """Meridian (north) and prime-vertical (east) radii of curvature, m."""
    e2 = WGS84_F * (2.0 - WGS84_F)
    s = math.sin(lat_rad)
    den = math.sqrt(1.0 - e2 * s * s)
    r_n = WGS84_A_M * (1.0 - e2) / den**3
    r_e = WGS84_A_M / den
    return r_n, r_e


def enu_to_geodetic(p_enu_m: np.ndarray, origin_lat_deg: float, origin_lon_deg: float,
                    origin_alt_m: float) -> tuple[float, float, float]:
    """Local ENU position (m) about a geodetic origin -> (lat_deg, lon_deg, alt_m).

    Flat-earth (tangent-plane) approximation with the WGS-84 radii at the
    origin; error below 1 cm within 2 km of the origin, which covers a mission.
    """
    e, n, u = (float(x) for x in np.asarray(p_enu_m, dtype=np.float64).reshape(3))
    lat0 = math.radians(origin_lat_deg)
    r_n, r_e = _radii(lat0)
    lat = origin_lat_deg + math.degrees(n / r_n)
    lon = origin_lon_deg + math.degrees(e / (r_e * math.cos(lat0)))
    return lat, lon, origin_alt_m + u


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin_lat_deg: float,
                    origin_lon_deg: float, origin_alt_m: float) -> np.ndarray:
    """Inverse of :func:`enu_to_geodetic`: ``[3] float64``, m, ENU."""
    lat0 = math.radians(origin_lat_deg)
    r_n, r_e = _radii(lat0)
    n = math.radians(lat_deg - origin_lat_deg) * r_n
    e = math.radians(lon_deg - origin_lon_deg) * r_e * math.cos(lat0)
    return np.array([e, n, alt_m - origin_alt_m])


def tangent_plane_factors(origin_lat_deg: float) -> tuple[float, float, float]:
    """``(r_n, r_e, cos(lat0))`` at the origin latitude: the meridian and prime-vertical radii
    of curvature (m) and the cosine of the origin latitude used by :func:`geodetic_to_enu`.

    For hot loops (the SITL converts every 1/120 s step): with these,
    ``e = radians(lon - lon0) * r_e * cos_lat0``, ``n = radians(lat - lat0) * r_n`` are the
    very operations of :func:`geodetic_to_enu`, in the same order, so the result is bitwise equal.
    """
    lat0 = math.radians(origin_lat_deg)
    r_n, r_e = _radii(lat0)
    return r_n, r_e, math.cos(lat0)


def euler_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Body FRD attitude w.r.t. NED as ZYX Euler angles -> unit quaternion ``(w, x, y, z)``.

    The MAVLink convention (ATTITUDE_QUATERNION, SET_ATTITUDE_TARGET.q): roll
    about body x (right wing down positive), pitch about y (nose up positive),
    yaw about NED z (heading from north, clockwise).
    """
    cr, sr = math.cos(roll_rad / 2.0), math.sin(roll_rad / 2.0)
    cp, sp = math.cos(pitch_rad / 2.0), math.sin(pitch_rad / 2.0)
    cy, sy = math.cos(yaw_rad / 2.0), math.sin(yaw_rad / 2.0)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quaternion_to_euler(q_wxyz) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_quaternion`: ``(roll, pitch, yaw)`` rad (quaternion normalised first).

    Raises ``ValueError`` for a non-finite or zero quaternion.
    """
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers, got {q_wxyz!r}")
    nrm = float(np.linalg.norm(q))
    if nrm < 1e-9:
        raise ValueError("quaternion must be non-zero")
    w, x, y, z = q / nrm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def geodetic_scale_m_per_deg(origin_lat_deg: float) -> tuple[float, float]:
    """(metres per degree of latitude, metres per degree of longitude) at the origin.

    The linear factors of :func:`geodetic_to_enu` / :func:`enu_to_geodetic`
    (``n = dlat * s_lat``, ``e = dlon * s_lon``), for hot loops that convert
    every step.
    """
    lat0 = math.radians(origin_lat_deg)
    r_n, r_e = _radii(lat0)
    return math.radians(1.0) * r_n, math.radians(1.0) * r_e * math.cos(lat0)
