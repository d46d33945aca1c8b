"""Companion-side wind estimate (companion/guidance/wind.py) and the air-relative actuator (issue 15)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.guidance.wind import WindEstimator, wind_from_air_data
from companion.pipeline.actuate import Actuator


def test_wind_triangle_recovers_a_crosswind_with_crab():
    w_true = np.array([0.0, -6.0, 0.0])               # from north, 6 m/s
    V, track_enu = 25.0, 0.0                           # ground track east
    crab = math.asin(6.0 / V)                          # heading into the wind (north of east)
    psi_ned = math.pi / 2 - crab                       # NED heading
    v_air = V * np.array([math.sin(psi_ned), math.cos(psi_ned), 0.0])
    w = wind_from_air_data(v_air + w_true, V, psi_ned)
    assert w == pytest.approx(w_true, abs=1e-12)
    assert track_enu == pytest.approx(math.atan2(*(v_air + w_true)[[1, 0]]), abs=1e-12)


def test_estimator_gate_hysteresis_and_filter():
    e = WindEstimator(tau_s=5.0, on_mps=1.5, off_mps=1.0)
    psi = math.pi / 2                                  # heading east
    calm = np.array([25.0, 0.8, 0.0])                  # 0.8 m/s residual: below the gate
    for k in range(100):
        assert not e.update(0.5 * k, calm, 25.0, psi).any()
    windy = np.array([25.0, -6.0, 0.0])
    out = [e.update(50 + 0.5 * k, windy, 25.0, psi) for k in range(200)]
    assert out[-1] == pytest.approx([0.0, -6.0, 0.0], abs=1e-6)
    first_on = next(i for i, w in enumerate(out) if w.any())
    assert 0 < first_on < 10                            # 1.5 / 6.8 of the step: ~1.3 s at tau 5 s
    e.update(200.0, np.array([25.0, -1.2, 0.0]), 25.0, psi)
    for k in range(100):                                # decays toward 1.2 m/s: stays on above 1.0
        w = e.update(200.5 + 0.5 * k, np.array([25.0, -1.2, 0.0]), 25.0, psi)
    assert w[1] == pytest.approx(-1.2, abs=0.01)
    before = e.filtered_enu_mps.copy()
    e.update(260.0, windy, float("nan"), psi)           # no air data: the filter holds
    assert e.filtered_enu_mps == pytest.approx(before)


def test_actuator_without_airspeed_or_in_calm_is_unchanged():
    a1, a2 = Actuator(), Actuator()
    pos, vel, cmd = np.zeros(3), np.array([25.0, 0.0, 0.0]), np.array([26.0, 1.0, 0.5])
    for k in range(10):
        x1, s1 = a1.update(0.5 * k, pos, vel, math.pi / 2, cmd)
        x2, s2 = a2.update(0.5 * k, pos, vel, math.pi / 2, cmd, airspeed_mps=25.0)
        assert np.array_equal(x1, x2) and repr(s1) == repr(s2)


def test_actuator_in_headwind_uses_airspeed_for_angle_of_attack():
    """Heading north into a 6 m/s headwind at 25 m/s airspeed (19 m/s ground speed): the setpoint is the
    calm one at 25 m/s; on ground speed alone the companion sees 19 m/s, below its speed band: full
    thrust and the underspeed protection's descent although the airspeed is nominal."""
    psi = 0.0
    wind, calm = Actuator(), Actuator()
    v_air = np.array([0.0, 25.0, 0.0])
    w = np.array([0.0, -6.0, 0.0])
    for k in range(60):
        _, sw = wind.update(0.5 * k, np.zeros(3), v_air + w, psi, v_air + w, airspeed_mps=25.0)
        _, sc = calm.update(0.5 * k, np.zeros(3), v_air, psi, v_air, airspeed_mps=25.0)
    assert wind.wind_enu_mps == pytest.approx(w, abs=1e-3)
    assert sw.pitch_rad == pytest.approx(sc.pitch_rad, abs=1e-3)
    assert sw.thrust == pytest.approx(sc.thrust, abs=1e-3)
    ground_only = Actuator()
    for k in range(60):
        _, sg = ground_only.update(0.5 * k, np.zeros(3), v_air + w, psi, v_air + w)
    assert abs(sg.pitch_rad - sc.pitch_rad) > math.radians(1.0) and sg.thrust > sc.thrust + 0.2
