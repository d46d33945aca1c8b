"""The committed envelope.json is what scripts/aircraft_envelope.py measures from the model now.

Slow tier (about 10 s): re-measures the envelope from JSBSim and compares it with the
committed file, so a model change without a regenerated envelope fails here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.envelope import load_envelope
from sitl.envelope_measure import analytic_envelope, measure_envelope


@pytest.mark.slow
def test_committed_envelope_matches_fresh_measurement():
    env = load_envelope()
    fresh, extra = measure_envelope()
    for name in ("stall_speed_mps", "min_airspeed_mps", "max_airspeed_mps", "max_climb_rate_mps",
                 "max_sink_rate_mps", "max_sustained_load_factor", "cl_max"):
        a, b = getattr(env, name), getattr(fresh, name)
        assert abs(a - b) <= 0.01 * abs(b) + 1e-9, f"{name}: committed {a} vs measured {b}"
    np.testing.assert_allclose(env.trim_alpha_rad, fresh.trim_alpha_rad, atol=math.radians(0.01))
    np.testing.assert_allclose(env.max_thrust_table_n, fresh.max_thrust_table_n, rtol=0.01)


@pytest.mark.slow
def test_measured_envelope_agrees_with_closed_form_where_it_should():
    meas = load_envelope()
    ana, _ = analytic_envelope()
    # max level speed: thrust = drag, same propeller tables and polar -> within 3 %
    assert abs(meas.max_airspeed_mps - ana.max_airspeed_mps) / ana.max_airspeed_mps < 0.03
    # cruise trim throttle within 0.02, trim alpha within 0.3 deg (elevator lift and density differ)
    assert abs(float(meas.trim_throttle_at(25.0)) - float(ana.trim_throttle_at(25.0))) < 0.02
    assert abs(float(meas.trim_alpha_at(25.0)) - float(ana.trim_alpha_at(25.0))) < math.radians(0.3)
    # the elevator limits the steady minimum speed above the aerodynamic stall
    assert meas.stall_speed_mps > ana.stall_speed_mps
