"""Issue 16: the SITL's per-step fast paths give the same numbers as the records they replace."""
import dataclasses
import math

import numpy as np

from companion import frames
from sitl import control
from sitl.mavlink_surface import VehicleState, fast_vehicle_state


def test_tangent_plane_factors_reproduce_geodetic_to_enu_bitwise():
    rng = np.random.default_rng(7)
    for lat0, lon0, alt0 in ((47.397742, 8.545594, 0.0), (-33.9, 151.2, 12.5), (0.0, -179.9, -3.0)):
        r_n, r_e, c = frames.tangent_plane_factors(lat0)
        for dlat, dlon, alt in rng.uniform((-0.02, -0.02, 0.0), (0.02, 0.02, 500.0), size=(200, 3)):
            lat, lon = lat0 + dlat, lon0 + dlon
            ref = frames.geodetic_to_enu(lat, lon, alt, lat0, lon0, alt0)
            fast = (math.radians(lon - lon0) * r_e * c, math.radians(lat - lat0) * r_n, alt - alt0)
            assert tuple(float(v) for v in ref) == fast      # exact, not approximate


def test_fast_vehicle_state_is_the_same_record():
    p, v = np.array([1.0, 2.0, 3.0]), np.array([25.0, 0.5, -0.1])
    args = (p, v, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03, 24.5, 0.55, 0.004)
    a, b = VehicleState(*args), fast_vehicle_state(*args)
    assert type(b) is VehicleState
    assert a == b and repr(a) == repr(b)
    assert b.body_rates_rps == (0.01, 0.02, -0.03)
    assert dataclasses.replace(b, roll_rad=0.5).roll_rad == 0.5
    try:
        b.roll_rad = 1.0
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("fast_vehicle_state's record must stay frozen")


def test_update_surfaces_equals_update_step_for_step():
    ca, cb = control.AttitudeController(), control.AttitudeController()
    rng = np.random.default_rng(3)
    for k in range(300):
        st = VehicleState(np.zeros(3), np.zeros(3), *rng.uniform(-0.5, 0.5, 6), rng.uniform(15.0, 35.0), 0.5,
                          rng.uniform(-0.05, 0.05))
        tgt = (0.6 * math.sin(k / 20), 0.1 * math.cos(k / 30), 0.5 + 0.3 * math.sin(k / 7))
        cmd = ca.update(*tgt, st)
        assert isinstance(cmd, control.SurfaceCommand)
        assert dataclasses.astuple(cmd) == cb.update_surfaces(*tgt, st)
    assert ca.integrators == cb.integrators
