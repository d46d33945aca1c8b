"""companion.setpoint: ENU acceleration -> SET_ATTITUDE_TARGET fields (closed forms, limits)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames
from companion import kinetics as K
from companion.envelope import load_envelope
from companion.setpoint import TYPE_MASK_ATTITUDE_THRUST, accel_to_attitude_setpoint

ENV = load_envelope()
G = K.PointMassParams.from_envelope(ENV).gravity_mps2


def test_zero_accel_level_flight_is_wings_level_trim():
    v = np.array([25.0, 0.0, 0.0])  # flying east
    sp = accel_to_attitude_setpoint(np.zeros(3), v, math.pi / 2, ENV)
    assert abs(sp.roll_rad) < 1e-12
    assert abs(sp.load_factor - 1.0) < 1e-12
    # level flight: pitch = trim alpha at 25 m/s
    assert abs(sp.pitch_rad - float(ENV.trim_alpha_at(25.0))) < 1e-12
    # thrust = drag / T_max(V)
    d = float(K.drag_n(25.0, 1.0, K.PointMassParams.from_envelope(ENV)))
    assert abs(sp.thrust - d / float(ENV.max_thrust_at(25.0))) < 1e-12
    assert sp.type_mask == TYPE_MASK_ATTITUDE_THRUST == 7
    assert not sp.saturated


def test_left_acceleration_gives_left_roll_with_sec_phi_load_factor():
    # flying north (chi = pi/2); left is west (-x). Coordinated level turn a = g tan(20 deg).
    v = np.array([0.0, 25.0, 0.0])
    phi = math.radians(20.0)
    sp = accel_to_attitude_setpoint(np.array([-G * math.tan(phi), 0.0, 0.0]), v, 0.0, ENV)
    assert abs(sp.roll_rad + phi) < 1e-12          # left = negative aircraft roll
    assert abs(sp.bank_rad - phi) < 1e-12          # paper phi positive
    assert abs(sp.load_factor - 1 / math.cos(phi)) < 1e-12
    np.testing.assert_allclose(sp.achieved_accel_enu_mps2, sp.commanded_accel_enu_mps2, atol=1e-9)


def test_quaternion_matches_euler_and_frames_roundtrip(rng):
    for _ in range(20):
        a = rng.normal(0, 2.0, 3)
        v = np.array([*rng.normal(0, 1, 2), 0.0])
        v = 25.0 * v / np.linalg.norm(v)
        yaw = rng.uniform(-math.pi, math.pi)
        sp = accel_to_attitude_setpoint(a, v, yaw, ENV)
        assert abs(np.linalg.norm(sp.quaternion_wxyz) - 1.0) < 1e-12
        r, p, y = frames.quaternion_to_euler(sp.quaternion_wxyz)
        assert abs(r - sp.roll_rad) < 1e-9 and abs(p - sp.pitch_rad) < 1e-9
        assert abs(frames.heading_ned_to_track(y) - frames.heading_ned_to_track(yaw)) < 1e-9 or \
            abs(abs(frames.heading_ned_to_track(y) - frames.heading_ned_to_track(yaw)) - 2 * math.pi) < 1e-9


def test_climb_command_raises_pitch_by_lead_and_alpha():
    v = np.array([25.0, 0.0, 0.0])
    sp0 = accel_to_attitude_setpoint(np.zeros(3), v, math.pi / 2, ENV, horizon_s=0.12)
    sp1 = accel_to_attitude_setpoint(np.array([0.0, 0.0, 2.0]), v, math.pi / 2, ENV, horizon_s=0.12)
    # gamma_dot = a_z / V at gamma = 0; n = 1 + a_z/g
    n = 1 + 2.0 / G
    assert abs(sp1.load_factor - n) < 1e-12
    expected = 0.12 * 2.0 / 25.0 + float(ENV.alpha_for_load_factor(25.0, n))
    assert abs(sp1.pitch_rad - expected) < 1e-12
    assert sp1.pitch_rad > sp0.pitch_rad


def test_out_of_envelope_command_is_saturated_and_reported():
    v = np.array([25.0, 0.0, 0.0])
    sp = accel_to_attitude_setpoint(np.array([0.0, 40.0, 0.0]), v, math.pi / 2, ENV)
    assert sp.saturated
    assert abs(sp.roll_rad) <= ENV.max_bank_rad + 1e-12
    assert 0.0 <= sp.thrust <= 1.0
    assert np.linalg.norm(sp.achieved_accel_enu_mps2) < np.linalg.norm(sp.commanded_accel_enu_mps2)
    sp = accel_to_attitude_setpoint(np.array([30.0, 0.0, 0.0]), v, math.pi / 2, ENV)
    assert sp.thrust == 1.0 and sp.saturated
    sp = accel_to_attitude_setpoint(np.array([0.0, 0.0, 60.0]), v, math.pi / 2, ENV)
    assert abs(sp.pitch_rad) <= math.radians(20.0) + 1e-12


@pytest.mark.parametrize("a,v,yaw", [
    ([np.nan, 0, 0], [25, 0, 0], 0.0),
    ([0, 0], [25, 0, 0], 0.0),
    ([0, 0, 0], [0.1, 0, 0], 0.0),
    ([0, 0, 0], [25, 0, 0], float("inf")),
])
def test_bad_input_raises(a, v, yaw):
    with pytest.raises(ValueError):
        accel_to_attitude_setpoint(np.array(a, dtype=float), np.array(v, dtype=float), yaw, ENV)


def test_scalar_path_equals_vectorised_kinetics(rng):
    par = K.PointMassParams.from_envelope(ENV)
    for _ in range(50):
        a = rng.normal(0, 4.0, 3)
        v = rng.normal(0, 1, 3) * np.array([1, 1, 0.1])
        v = rng.uniform(20, 34) * v / np.linalg.norm(v)
        sp = accel_to_attitude_setpoint(a, v, 0.0, ENV)
        x = K.state_from_velocity(np.zeros(3), v)
        V, gam, chi = x[K.AIRSPEED_MPS], x[K.GAMMA_RAD], x[K.CHI_RAD]
        req = K.accel_to_controls(a, V, gam, chi, par)
        sat = K.saturate_controls(req, V, ENV)
        np.testing.assert_allclose(sp.requested.as_array(), req.as_array(), rtol=1e-12, atol=1e-12)
        assert abs(sp.bank_rad - float(sat.bank_rad)) < 1e-12
        assert abs(sp.load_factor - float(sat.load_factor)) < 1e-12
        assert abs(sp.thrust_n - float(sat.thrust_n)) < 1e-9
        np.testing.assert_allclose(sp.achieved_accel_enu_mps2, K.controls_to_accel(sat, V, gam, chi, par),
                                   atol=1e-9)


def test_tracker_integrates_commanded_flight_path_and_resets():
    from companion.setpoint import AccelSetpointTracker

    tr = AccelSetpointTracker(ENV, horizon_s=0.05, max_gamma_error_rad=math.radians(5.0))
    v = np.array([25.0, 0.0, 0.0])
    a = np.array([0.0, 0.0, 1.0])
    sp0 = tr.update(10.0, a, v, math.pi / 2)
    direct = accel_to_attitude_setpoint(a, v, math.pi / 2, ENV, horizon_s=0.05)
    assert sp0.gamma_ref_rad == sp0.gamma_rad == 0.0
    assert abs(sp0.pitch_rad - direct.pitch_rad) < 1e-12
    # 0.1 s later, same (level) velocity: the reference advanced by gamma_dot * dt
    sp1 = tr.update(10.1, a, v, math.pi / 2)
    assert abs(sp1.gamma_ref_rad - sp0.gamma_dot_rps * 0.1) < 1e-12
    assert sp1.pitch_rad > sp0.pitch_rad
    # the reference never leaves the measured gamma by more than the limit
    for k in range(2, 200):
        sp = tr.update(10.0 + 0.1 * k, a, v, math.pi / 2)
    assert abs(sp.gamma_ref_rad - sp.gamma_rad) <= math.radians(5.0) + 1e-12
    # a time gap (or reset) restarts from the measured flight path
    assert tr.update(100.0, a, v, math.pi / 2).gamma_ref_rad == 0.0
    tr.reset()
    assert tr.update(100.05, a, v, math.pi / 2).gamma_ref_rad == 0.0
    with pytest.raises(ValueError):
        tr.update(float("nan"), a, v, 0.0)
    with pytest.raises(ValueError):
        AccelSetpointTracker(ENV, horizon_s=-1.0)


def test_thrust_lead_raises_thrust_while_pulling_up():
    v = np.array([25.0, 0.0, 0.0])
    a = np.array([0.0, 0.0, 1.5])
    lead = accel_to_attitude_setpoint(a, v, 0.0, ENV, thrust_lead_s=0.4)
    none = accel_to_attitude_setpoint(a, v, 0.0, ENV, thrust_lead_s=0.0)
    assert lead.thrust_n == none.thrust_n                     # the record keeps eq. (9) itself
    # eq. (9) at gamma_lead = gamma_dot * 0.4 (level now, no horizontal command):
    # m sin(gamma_lead) (a_z + g) more thrust, less a slightly smaller induced drag (5 % band)
    g_lead = lead.gamma_dot_rps * 0.4
    extra = 11.0 * math.sin(g_lead) * (1.5 + G)
    t_max = float(ENV.max_thrust_at(25.0))
    assert abs((lead.thrust - none.thrust) * t_max - extra) < 0.05 * extra
