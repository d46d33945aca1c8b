import math

import numpy as np
import pytest

from companion import frames
from companion.records import FormationTargets, RangeDopplerReport


def test_enu_ned_roundtrip(rng):
    v = rng.normal(size=(10, 3))
    ned = frames.enu_to_ned(v)
    np.testing.assert_allclose(ned[:, 0], v[:, 1])
    np.testing.assert_allclose(ned[:, 1], v[:, 0])
    np.testing.assert_allclose(ned[:, 2], -v[:, 2])
    np.testing.assert_allclose(frames.ned_to_enu(ned), v, rtol=0, atol=0)


def test_enu_ned_bad_shape():
    with pytest.raises(ValueError, match="length 3"):
        frames.enu_to_ned(np.zeros(4))


@pytest.mark.parametrize("track", [0.0, 0.3, math.pi / 2, 2.5, -2.0])
def test_track_heading_roundtrip(track):
    h = frames.track_to_heading_ned(track)
    assert 0.0 <= h < 2 * math.pi
    assert math.isclose(frames.heading_ned_to_track(h), track, abs_tol=1e-12)


def test_east_track_is_heading_90deg():
    assert math.isclose(frames.track_to_heading_ned(0.0), math.pi / 2)


def test_geodetic_roundtrip(rng):
    p = rng.uniform(-1500, 1500, size=3)
    lat, lon, alt = frames.enu_to_geodetic(p, 47.397742, 8.545594, 488.0)
    np.testing.assert_allclose(frames.geodetic_to_enu(lat, lon, alt, 47.397742, 8.545594, 488.0), p, atol=1e-6)
    # 1 degree of latitude is about 111.2 km at 47 deg
    lat1, _, _ = frames.enu_to_geodetic([0, 1000.0, 0], 47.0, 8.0, 0.0)
    assert abs((lat1 - 47.0) * 111_200 - 1000.0) < 5.0


def test_records_validate():
    with pytest.raises(ValueError, match="range_var_m2"):
        RangeDopplerReport(1, 0.0, 10.0, 1.0, 0.0, 1.0, 20.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="sensor_position_enu_m"):
        RangeDopplerReport(1, 0.0, 10.0, 1.0, 1.0, 1.0, 20.0, [np.nan, 0, 0], np.zeros(3))
    with pytest.raises(ValueError, match="unique"):
        FormationTargets(0.0, (1, 1), np.zeros((2, 3)), np.zeros(2), np.zeros(3), np.zeros(3), 20.0)
