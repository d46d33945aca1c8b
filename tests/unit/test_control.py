"""sitl.control: signs, limits, reset and closed-form behaviour of the pure control laws."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from sitl import control as C


@dataclass
class _St:
    roll_rad: float = 0.0
    pitch_rad: float = 0.05
    body_rates_rps: tuple = (0.0, 0.0, 0.0)
    airspeed_mps: float = 25.0
    beta_rad: float = 0.0


def test_attitude_signs_and_zero_at_target():
    c = C.AttitudeController(dt_s=0.01)
    cmd = c.update(0.0, 0.05, 0.4, _St())
    assert abs(cmd.aileron) < 1e-12 and abs(cmd.elevator) < 1e-12 and abs(cmd.rudder) < 1e-12
    assert cmd.throttle == 0.4
    c.reset()
    assert c.update(0.3, 0.05, 0.4, _St()).aileron > 0          # roll right -> +aileron
    c.reset()
    assert c.update(0.0, 0.2, 0.4, _St()).elevator < 0          # nose up -> -elevator (TE up)
    c.reset()
    assert c.update(0.0, 0.05, 0.4, _St(beta_rad=0.05)).rudder < 0  # slip right -> nose right (-rudder)


def test_proportional_roll_gain_closed_form():
    g = C.AttitudeGains(roll_ki=0.0, roll_k_ff_r=0.0)
    c = C.AttitudeController(g, dt_s=0.01)
    cmd = c.update(0.2, 0.05, 0.5, _St(airspeed_mps=50.0))  # scaler 25/50 = 0.5
    assert abs(cmd.aileron - 0.5 * g.roll_kp * 0.2) < 1e-12


def test_integrator_accumulates_and_reset_clears():
    c = C.AttitudeController(dt_s=0.01)
    for _ in range(200):
        c.update(0.02, 0.05, 0.4, _St())
    i_roll, _ = c.integrators
    assert i_roll > 0
    c.reset()
    assert c.integrators == (0.0, 0.0)


def test_outputs_clipped_and_bad_input_raises():
    c = C.AttitudeController(dt_s=0.01)
    cmd = c.update(3.0, -3.0, 7.0, _St(airspeed_mps=5.0))
    assert -1 <= cmd.aileron <= 1 and -1 <= cmd.elevator <= 1 and cmd.throttle == 1.0
    with pytest.raises(ValueError):
        c.update(float("nan"), 0.0, 0.5, _St())
    with pytest.raises(ValueError):
        C.AttitudeController(dt_s=0.0)
    with pytest.raises(ValueError):
        C.AttitudeGains(roll_kp=-1.0)


def test_loiter_guidance_on_circle_gives_coordinated_bank():
    # on a CW circle of radius 200 m, flying tangentially: roll = atan(V^2/(g R)) (right, positive)
    r, v = 200.0, 25.0
    pos = (200.0, 0.0, 100.0)          # east of the centre
    vel = (0.0, -v, 0.0)               # CW seen from above: heading south there
    roll = C.loiter_guidance(pos, vel, (0.0, 0.0, 100.0), r, direction=-1)
    assert abs(roll - math.atan(v * v / (C.GRAVITY_MPS2 * r))) < 1e-9
    roll_ccw = C.loiter_guidance(pos, (0.0, v, 0.0), (0.0, 0.0, 100.0), r, direction=1)
    assert abs(roll_ccw + math.atan(v * v / (C.GRAVITY_MPS2 * r))) < 1e-9
    # far outside the circle: turn toward it and respect the limit
    far = C.loiter_guidance((2000.0, 0.0, 0.0), (0.0, v, 0.0), (0.0, 0.0, 0.0), r, direction=-1)
    assert abs(far) <= C.LoiterParams().max_roll_rad + 1e-12
    with pytest.raises(ValueError):
        C.loiter_guidance(pos, vel, (0, 0, 0), r, direction=0)
    with pytest.raises(ValueError):
        C.loiter_guidance(pos, vel, (0, 0, 0), -1.0)


def test_speed_height_controller_directions_and_reset():
    sh = C.SpeedHeightController(0.4, 0.05, dt_s=0.01)
    p0, t0 = sh.update(100.0, 25.0, 100.0, 0.0, 25.0)
    assert abs(p0 - 0.05) < 1e-12 and abs(t0 - 0.4) < 1e-12
    p_up, t_up = sh.update(120.0, 25.0, 100.0, 0.0, 25.0)
    assert p_up > p0 and t_up > t0
    sh.reset()
    p_slow, t_slow = sh.update(100.0, 28.0, 100.0, 0.0, 25.0)
    assert t_slow > t0


def test_fbwa_mapping_limits():
    lim = C.FbwaLimits()
    assert C.fbwa_targets(1.0, 1.0, 0.5) == (lim.max_roll_rad, lim.max_pitch_rad, 0.5)
    r, p, t = C.fbwa_targets(-2.0, -1.0, 2.0)
    assert r == -lim.max_roll_rad and p == lim.min_pitch_rad and t == 1.0


def test_wrap_pi():
    assert abs(C.wrap_pi(3 * math.pi / 2) + math.pi / 2) < 1e-12
    assert C.wrap_pi(math.pi) == pytest.approx(math.pi)
