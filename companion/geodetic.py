"""Global frame (issue 12 item 3): WGS-84 geodetic <-> ECEF <-> ENU about the mission origin, the
companion's ENU state from GLOBAL_POSITION_INT, and when LOCAL_POSITION_NED may be used.

Pure numpy, own code (no pymap3d: three closed forms and one fixed-point iteration, tested in
``tests/unit/test_geodetic.py`` against closed-form points, an independently built ENU basis and
round trips, < 1 mm over 10 km). Every aircraft's position is expressed in ONE frame, the ENU
tangent frame at the scenario's mission origin, whatever its own EKF origin is.

Frames and units: geodetic ``lat_deg`` / ``lon_deg`` (WGS-84, degrees), ``alt_m`` (m);
``ECEF`` (earth-centred earth-fixed, m); ``ENU`` (east-north-up at an origin, m). Arrays
``[..., 3] float64``.

Altitude datum (deviation, stated): MAVLink GLOBAL_POSITION_INT.alt / GPS_GLOBAL_ORIGIN.altitude /
HOME_POSITION.altitude are above mean sea level, not the ellipsoid. The mission origin's
``alt_m`` must be given in the same datum (AMSL) and is used as if it were ellipsoidal height: the
ENU up of a point is then its AMSL difference to the origin (exact where the geoid is parallel to
the ellipsoid), and the horizontal error is (geoid height / earth radius) * distance, < 0.1 m at
10 km for a geoid height of 60 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.constants import WGS84_A_M, WGS84_F
from companion.frames import ned_to_enu

__all__ = ["GeodeticOrigin", "geodetic_to_ecef", "ecef_to_geodetic", "enu_rotation", "ecef_to_enu", "enu_to_ecef",
           "geodetic_to_enu", "enu_to_geodetic", "GlobalEnuState", "enu_state_from_global_position_int",
           "origin_from_mavlink", "PositionSource", "position_source", "LOCAL_ORIGIN_MATCH_TOL_M"]

#: first eccentricity squared of WGS-84
WGS84_E2: float = WGS84_F * (2.0 - WGS84_F)
#: semi-minor axis, m
WGS84_B_M: float = WGS84_A_M * (1.0 - WGS84_F)
#: an EKF origin within this distance (m) of the mission origin counts as equal to it
LOCAL_ORIGIN_MATCH_TOL_M: float = 0.5


@dataclass(frozen=True)
class GeodeticOrigin:
    """A geodetic point: WGS-84 latitude / longitude (deg), altitude (m, AMSL as MAVLink)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for k, lim in (("lat_deg", 90.0), ("lon_deg", 180.0), ("alt_m", 1e6)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > lim:
                raise ValueError(f"{k}: must be finite and within +-{lim:g}, got {v!r}")


def geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """WGS-84 geodetic -> ECEF ``[..., 3]`` (m). Closed form: ``N = a / sqrt(1 - e^2 sin^2 lat)``,
    ``x = (N + h) cos lat cos lon``, ``y = (N + h) cos lat sin lon``, ``z = (N (1 - e^2) + h) sin lat``."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(alt_m, dtype=np.float64)
    s, c = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
    return np.stack(np.broadcast_arrays((n + h) * c * np.cos(lon), (n + h) * c * np.sin(lon),
                                        (n * (1.0 - WGS84_E2) + h) * s), axis=-1)


def ecef_to_geodetic(ecef_m, iterations: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF ``[..., 3]`` (m) -> (lat_deg, lon_deg, alt_m). Fixed-point iteration on the geodetic
    latitude, ``lat = atan2(z, p (1 - e^2 N / (N + h)))`` with ``h = p cos lat + z sin lat - a^2 / N``
    (valid at the poles); 6 iterations converge below 1e-12 rad for |h| < 1000 km."""
    e = np.asarray(ecef_m, dtype=np.float64)
    if e.shape[-1] != 3:
        raise ValueError(f"ecef_to_geodetic: last axis must have length 3, got shape {e.shape}")
    x, y, z = e[..., 0], e[..., 1], e[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(iterations):
        s, c = np.sin(lat), np.cos(lat)
        n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
        h = p * c + z * s - WGS84_A_M * WGS84_A_M / n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    s, c = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
    h = p * c + z * s - WGS84_A_M * WGS84_A_M / n
    return np.degrees(lat), np.degrees(lon), h


def enu_rotation(lat_deg: float, lon_deg: float) -> np.ndarray:
    """``[3, 3]`` rotation ECEF -> ENU at (lat, lon): rows are the east, north, up unit vectors in ECEF."""
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


def ecef_to_enu(ecef_m, origin: GeodeticOrigin) -> np.ndarray:
    """ECEF ``[..., 3]`` (m) -> ENU ``[..., 3]`` (m) about ``origin``: ``R (p - p0)``."""
    p0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    return (np.asarray(ecef_m, dtype=np.float64) - p0) @ enu_rotation(origin.lat_deg, origin.lon_deg).T


def enu_to_ecef(enu_m, origin: GeodeticOrigin) -> np.ndarray:
    """ENU ``[..., 3]`` (m) about ``origin`` -> ECEF ``[..., 3]`` (m): ``p0 + R^T e``."""
    p0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    return p0 + np.asarray(enu_m, dtype=np.float64) @ enu_rotation(origin.lat_deg, origin.lon_deg)


def geodetic_to_enu(lat_deg, lon_deg, alt_m, origin: GeodeticOrigin) -> np.ndarray:
    """WGS-84 geodetic -> ENU ``[..., 3]`` (m) about ``origin`` (exact, through ECEF)."""
    return ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, alt_m), origin)


def enu_to_geodetic(enu_m, origin: GeodeticOrigin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ENU ``[..., 3]`` (m) about ``origin`` -> (lat_deg, lon_deg, alt_m), exact (unlike the flat-earth
    ``companion.frames.enu_to_geodetic``)."""
    return ecef_to_geodetic(enu_to_ecef(enu_m, origin))


@dataclass(frozen=True)
class GlobalEnuState:
    """A companion's state in the mission ENU frame: ``pos_enu_m`` ``[3]`` (m), ``vel_enu_mps``
    ``[3]`` (m/s, the mission origin's axes), ``rel_alt_m`` (above home, m)."""

    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    rel_alt_m: float


def enu_state_from_global_position_int(lat_e7: int, lon_e7: int, alt_mm: int, relative_alt_mm: int, vx_cms: int,
                                       vy_cms: int, vz_cms: int, origin: GeodeticOrigin) -> GlobalEnuState:
    """GLOBAL_POSITION_INT fields -> :class:`GlobalEnuState` about the mission ``origin``.

    ``lat_e7`` / ``lon_e7``: degE7; ``alt_mm``: mm AMSL; ``relative_alt_mm``: mm above home;
    ``vx/vy/vz_cms``: cm/s NED at the aircraft. The velocity is rotated exactly from the aircraft's
    local NED axes into the origin's ENU axes (through ECEF; the axes differ by distance / earth
    radius, 1.6 mrad at 10 km). ValueError for latitude / longitude out of range (the caller drops
    and counts the message)."""
    if not (abs(int(lat_e7)) <= 900_000_000 and abs(int(lon_e7)) <= 1_800_000_000):
        raise ValueError(f"GLOBAL_POSITION_INT: lat {lat_e7} / lon {lon_e7} (degE7) out of range")
    lat, lon, alt = int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3
    pos = geodetic_to_enu(lat, lon, alt, origin)
    v_local_enu = ned_to_enu(np.array([vx_cms, vy_cms, vz_cms], dtype=np.float64) * 1e-2)
    v_ecef = v_local_enu @ enu_rotation(lat, lon)
    vel = v_ecef @ enu_rotation(origin.lat_deg, origin.lon_deg).T
    return GlobalEnuState(pos_enu_m=pos, vel_enu_mps=vel, rel_alt_m=int(relative_alt_mm) * 1e-3)


def origin_from_mavlink(latitude_e7: int, longitude_e7: int, altitude_mm: int) -> GeodeticOrigin:
    """GPS_GLOBAL_ORIGIN / HOME_POSITION fields (degE7, degE7, mm AMSL) -> :class:`GeodeticOrigin`."""
    return GeodeticOrigin(int(latitude_e7) * 1e-7, int(longitude_e7) * 1e-7, int(altitude_mm) * 1e-3)


@dataclass(frozen=True)
class PositionSource:
    """Which message the companion's position comes from: ``"LOCAL_POSITION_NED"`` or
    ``"GLOBAL_POSITION_INT"``, and why (a sentence for the start-up checks and the log)."""

    message: str
    reason: str

    @property
    def use_local_ned(self) -> bool:
        return self.message == "LOCAL_POSITION_NED"


def position_source(ekf_origin: GeodeticOrigin | None, mission_origin: GeodeticOrigin,
                    tol_m: float = LOCAL_ORIGIN_MATCH_TOL_M) -> PositionSource:
    """The rule: LOCAL_POSITION_NED only when its origin (GPS_GLOBAL_ORIGIN) is known and within
    ``tol_m`` (3-D, m) of the mission origin; otherwise GLOBAL_POSITION_INT converted with
    :func:`enu_state_from_global_position_int`."""
    if ekf_origin is None:
        return PositionSource("GLOBAL_POSITION_INT", "EKF origin unknown (no GPS_GLOBAL_ORIGIN yet)")
    d = float(np.linalg.norm(geodetic_to_enu(ekf_origin.lat_deg, ekf_origin.lon_deg, ekf_origin.alt_m,
                                             mission_origin)))
    if d <= tol_m:
        return PositionSource("LOCAL_POSITION_NED", f"EKF origin {d:.2f} m from the mission origin (<= {tol_m:g} m)")
    return PositionSource("GLOBAL_POSITION_INT", f"EKF origin {d:.1f} m from the mission origin (> {tol_m:g} m)")
