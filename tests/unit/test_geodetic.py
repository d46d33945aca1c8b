"""companion.geodetic: WGS-84 geodetic / ECEF / ENU against closed forms, an independently built ENU
basis and round trips (< 1 mm over 10 km); GLOBAL_POSITION_INT -> mission ENU; the LOCAL_POSITION_NED rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames
from companion.constants import WGS84_A_M, WGS84_F
from companion.geodetic import (GeodeticOrigin, ecef_to_enu, ecef_to_geodetic, enu_to_geodetic,
                                enu_state_from_global_position_int, geodetic_to_ecef, geodetic_to_enu,
                                origin_from_mavlink, position_source)

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)     # a mid-latitude field (Zurich area), m AMSL
E2 = WGS84_F * (2 - WGS84_F)


def test_closed_form_points():
    b = WGS84_A_M * (1 - WGS84_F)
    np.testing.assert_allclose(geodetic_to_ecef(0, 0, 0), [WGS84_A_M, 0, 0], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(90, 0, 0), [0, 0, b], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(-90, 0, 100), [0, 0, -b - 100], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(0, 90, 1000), [0, WGS84_A_M + 1000, 0], atol=1e-9)
    n45 = WGS84_A_M / math.sqrt(1 - E2 / 2)
    np.testing.assert_allclose(geodetic_to_ecef(45, 0, 0), [n45 / math.sqrt(2), 0, n45 * (1 - E2) / math.sqrt(2)],
                               atol=1e-9)


def test_ecef_geodetic_round_trip_everywhere_including_the_poles():
    rng = np.random.default_rng(12)
    lat = np.concatenate([rng.uniform(-90, 90, 500), [90.0, -90.0, 0.0]])
    lon = np.concatenate([rng.uniform(-180, 180, 500), [0.0, 45.0, 180.0]])
    alt = np.concatenate([rng.uniform(-500, 20_000, 500), [0.0, 100.0, 5000.0]])
    la, lo, h = ecef_to_geodetic(geodetic_to_ecef(lat, lon, alt))
    assert np.max(np.abs(la - lat)) < 1e-10                       # deg (~1e-5 m)
    assert np.max(np.abs(h - alt)) < 1e-6                         # m
    away = np.abs(lat) < 89.9                                     # longitude is undefined at the poles
    assert np.max(np.abs(((lo - lon + 180) % 360 - 180)[away])) < 1e-10


def _numeric_enu_basis(o: GeodeticOrigin) -> np.ndarray:
    """East / north / up unit vectors from finite differences of geodetic_to_ecef (independent of the
    closed-form rotation): east along d/dlon, north along d/dlat, up = east x north."""
    d = 1e-6
    de = geodetic_to_ecef(o.lat_deg, o.lon_deg + d, o.alt_m) - geodetic_to_ecef(o.lat_deg, o.lon_deg - d, o.alt_m)
    dn = geodetic_to_ecef(o.lat_deg + d, o.lon_deg, o.alt_m) - geodetic_to_ecef(o.lat_deg - d, o.lon_deg, o.alt_m)
    e, n = de / np.linalg.norm(de), dn / np.linalg.norm(dn)
    return np.array([e, n, np.cross(e, n)])


@pytest.mark.parametrize("o", [ORIGIN, GeodeticOrigin(-33.9, 151.2, 30.0), GeodeticOrigin(0.0, -179.99, 0.0),
                               GeodeticOrigin(78.2, 15.6, 10.0)])
def test_enu_matches_an_independent_basis_within_1_mm_at_10_km(o):
    rng = np.random.default_rng(3)
    enu = rng.uniform(-10_000, 10_000, (200, 3)) * np.array([1, 1, 0.05])
    p0 = geodetic_to_ecef(o.lat_deg, o.lon_deg, o.alt_m)
    ecef = p0 + enu @ _numeric_enu_basis(o)
    assert np.max(np.abs(ecef_to_enu(ecef, o) - enu)) < 1e-3     # m
    # a rotation: distances are kept
    np.testing.assert_allclose(np.linalg.norm(ecef_to_enu(ecef, o), axis=-1), np.linalg.norm(ecef - p0, axis=-1),
                               rtol=1e-12)


def test_enu_geodetic_round_trip_below_1_mm_over_10_km():
    rng = np.random.default_rng(7)
    enu = rng.uniform(-10_000, 10_000, (300, 3)) * np.array([1, 1, 0.1])
    lat, lon, alt = enu_to_geodetic(enu, ORIGIN)
    assert np.max(np.abs(geodetic_to_enu(lat, lon, alt, ORIGIN) - enu)) < 1e-3


def test_up_is_the_curvature_drop_and_the_flat_earth_horizontal_agrees_within_1_cm_at_2_km():
    # a point on the ellipsoid 2 km north: ENU up ~ -d^2 / (2 R_n), north ~ d. Origin ON the ellipsoid:
    # the flat-earth function uses the radii at altitude 0 (at 488 m it is 0.15 m long over 2 km)
    o = GeodeticOrigin(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    lat, lon, alt = frames.enu_to_geodetic(np.array([0.0, 2000.0, 0.0]), o.lat_deg, o.lon_deg, o.alt_m)
    e, n, u = geodetic_to_enu(lat, lon, alt, o)
    s = math.sin(math.radians(o.lat_deg))
    r_n = WGS84_A_M * (1 - E2) / (1 - E2 * s * s) ** 1.5
    assert abs(n - 2000.0) < 0.01 and abs(e) < 0.01
    assert u == pytest.approx(-2000.0**2 / (2 * r_n), abs=0.01)


def test_global_position_int_to_mission_enu():
    target = np.array([350.0, -420.0, 95.0])
    lat, lon, alt = enu_to_geodetic(target, ORIGIN)
    st = enu_state_from_global_position_int(round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1e3),
                                            95_000, 100, 200, -50, ORIGIN)
    assert np.max(np.abs(st.pos_enu_m - target)) < 0.02          # degE7 quantisation: 1.1 cm
    # NED (1, 2, -0.5) m/s at the aircraft -> ENU (2, 1, 0.5), axes differ by 0.07 mrad at 550 m
    np.testing.assert_allclose(st.vel_enu_mps, [2.0, 1.0, 0.5], atol=2e-3)
    assert st.rel_alt_m == pytest.approx(95.0)


def test_global_velocity_is_rotated_into_the_origin_axes_far_away():
    lat, lon, alt = enu_to_geodetic(np.array([0.0, 10_000.0, 0.0]), ORIGIN)   # 10 km north
    st = enu_state_from_global_position_int(round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1e3),
                                            0, 2500, 0, 0, ORIGIN)   # 25 m/s north, local level
    tilt = 10_000.0 / 6.37e6
    assert st.vel_enu_mps[1] == pytest.approx(25.0 * math.cos(tilt), abs=1e-3)
    assert st.vel_enu_mps[2] == pytest.approx(-25.0 * math.sin(tilt), abs=2e-3)   # local north dips


def test_bad_global_position_is_a_clear_error():
    with pytest.raises(ValueError, match="out of range"):
        enu_state_from_global_position_int(950_000_000, 0, 0, 0, 0, 0, 0, ORIGIN)
    with pytest.raises(ValueError, match="lat_deg"):
        GeodeticOrigin(float("nan"), 0.0, 0.0)


def test_local_position_ned_only_with_the_mission_origin():
    assert not position_source(None, ORIGIN).use_local_ned
    same = origin_from_mavlink(round(ORIGIN.lat_deg * 1e7), round(ORIGIN.lon_deg * 1e7), round(ORIGIN.alt_m * 1e3))
    src = position_source(same, ORIGIN)
    assert src.use_local_ned and "from the mission origin" in src.reason
    lat, lon, alt = enu_to_geodetic(np.array([300.0, 400.0, 0.0]), ORIGIN)       # an EKF origin 500 m away
    far = GeodeticOrigin(float(lat), float(lon), float(alt))
    src = position_source(far, ORIGIN)
    assert not src.use_local_ned and src.message == "GLOBAL_POSITION_INT" and "500.0 m" in src.reason
    lat, lon, alt = enu_to_geodetic(np.array([0.3, 0.0, 0.0]), ORIGIN)
    assert position_source(GeodeticOrigin(float(lat), float(lon), float(alt)), ORIGIN, tol_m=0.5).use_local_ned
