"""Closed forms, round trips and finite-difference checks of companion.kinetics (eq. (1)-(9))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import kinetics as K
from companion.envelope import load_envelope

ENV = load_envelope()
PAR = K.PointMassParams.from_envelope(ENV)
G = PAR.gravity_mps2


def _x(v=25.0, gam=0.0, chi=0.3, p=(10.0, -5.0, 100.0)):
    x = np.zeros(K.STATE_DIM)
    x[K.POSITION] = p
    x[K.AIRSPEED_MPS], x[K.GAMMA_RAD], x[K.CHI_RAD] = v, gam, chi
    return x


def test_zero_accel_level_flight_gives_wings_level_one_g_thrust_equals_drag():
    u = K.accel_to_controls(np.zeros(3), 25.0, 0.0, 0.7, PAR)
    assert abs(float(u.bank_rad)) < 1e-12
    assert abs(float(u.load_factor) - 1.0) < 1e-12
    d = float(K.drag_n(25.0, 1.0, PAR))
    # hand value at sea level: q = 0.5*1.225*625 = 382.8 Pa, C_L = 107.87/(382.8*0.55) = 0.5124,
    # D = 382.8*0.55*(0.043 + 0.0232*0.2625) = 10.33 N
    sea = K.PointMassParams(mass_kg=11.0, wing_area_m2=0.55, cd0=0.043, k_induced=0.0232,
                            air_density_kgpm3=1.225)
    assert abs(float(K.drag_n(25.0, 1.0, sea)) - 10.335) < 0.005
    q = 0.5 * PAR.air_density_kgpm3 * 625.0
    cl = 11.0 * G / (q * 0.55)
    assert abs(d - q * 0.55 * (0.043 + PAR.k_induced * cl * cl)) < 1e-9
    assert abs(float(u.thrust_n) - d) < 1e-9


@pytest.mark.parametrize("bank_deg", [10.0, 30.0, 45.0, 60.0])
def test_level_coordinated_turn_load_factor_is_sec_phi(bank_deg):
    # level turn at V: centripetal acceleration g tan(phi) to the left of the track (paper sign)
    v, chi = 25.0, 1.1
    phi = math.radians(bank_deg)
    a_c = G * math.tan(phi)
    left = np.array([-math.sin(chi), math.cos(chi), 0.0])
    u = K.accel_to_controls(a_c * left, v, 0.0, chi, PAR)
    assert abs(float(u.bank_rad) - phi) < 1e-12
    assert abs(float(u.load_factor) - 1.0 / math.cos(phi)) < 1e-12
    # turn rate from eq. (6) equals V / R with R = V^2 / (g tan phi)
    chi_dot = float(K.track_rate(_x(v=v, chi=chi), u, PAR))
    assert abs(chi_dot - G * math.tan(phi) / v) < 1e-12


def test_round_trip_accel_controls_accel(rng):
    p = 64
    a = rng.normal(0.0, 3.0, (p, 3))
    v = rng.uniform(18.0, 35.0, p)
    gam = rng.uniform(-0.3, 0.3, p)
    chi = rng.uniform(-math.pi, math.pi, p)
    u = K.accel_to_controls(a, v, gam, chi, PAR)
    back = K.controls_to_accel(u, v, gam, chi, PAR)
    assert back.shape == (p, 3)
    assert np.max(np.abs(back - a)) < 1e-9


def test_paper_option_matches_default_when_vertical_term_positive(rng):
    a = rng.normal(0.0, 2.0, (16, 3))
    v, gam, chi = 25.0, 0.05, 0.2
    u0 = K.accel_to_controls(a, v, gam, chi, PAR)
    u1 = K.accel_to_controls(a, v, gam, chi, PAR, paper=True)
    assert np.allclose(u0.bank_rad, u1.bank_rad, atol=1e-12)
    assert np.allclose(u0.load_factor, u1.load_factor, atol=1e-12)
    # a dive command steeper than gravity: default keeps n >= 0, paper gives n < 0
    u2 = K.accel_to_controls(np.array([0.0, 1.0, -15.0]), v, 0.0, 0.0, PAR)
    u3 = K.accel_to_controls(np.array([0.0, 1.0, -15.0]), v, 0.0, 0.0, PAR, paper=True)
    assert float(u2.load_factor) > 0 and float(u3.load_factor) < 0


def test_paper_eq5_literal_differs_from_corrected():
    u = K.Controls(0.3, 1.2, 20.0)
    x = _x()
    corrected = float(K.flight_path_rate(x, u, PAR))
    literal = float(K.flight_path_rate(x, u, PAR, paper=True))
    assert abs(corrected - G / 25.0 * (1.2 * math.cos(0.3) - 1.0)) < 1e-12
    assert abs(literal - corrected) > 1e-3
    assert abs(float(K.state_derivative(0.0, x, u, PAR, paper=True)[K.GAMMA_RAD]) - literal) < 1e-12
    assert abs(float(K.state_derivative(0.0, x, u, PAR)[K.GAMMA_RAD]) - corrected) < 1e-12


def test_finite_difference_positions_match_eq_1_to_3_and_accel(rng):
    # integrate with a tiny RK4 step and compare the position/velocity increments
    x = np.stack([_x(v=rng.uniform(20, 30), gam=rng.uniform(-0.2, 0.2), chi=rng.uniform(-3, 3))
                  for _ in range(8)])
    u = K.Controls(rng.uniform(-0.5, 0.5, 8), rng.uniform(0.7, 1.5, 8), rng.uniform(0, 40, 8))
    h = 1e-4
    xp = K.rk4_step(x, u, h, PAR)
    vel_fd = (xp[:, K.POSITION] - x[:, K.POSITION]) / h
    vel0 = K.velocity_enu(x)
    vel1 = K.velocity_enu(xp)
    # forward difference of position ~ mean velocity over the step (O(h^2))
    assert np.max(np.abs(vel_fd - 0.5 * (vel0 + vel1))) < 1e-6
    acc_fd = (vel1 - vel0) / h
    acc = K.controls_to_accel(u, x[:, K.AIRSPEED_MPS], x[:, K.GAMMA_RAD], x[:, K.CHI_RAD], PAR)
    assert np.max(np.abs(acc_fd - acc)) < 1e-3


def test_state_from_velocity_inverts_position_rate(rng):
    x = np.stack([_x(v=rng.uniform(20, 30), gam=rng.uniform(-0.4, 0.4), chi=rng.uniform(-3, 3))
                  for _ in range(5)])
    back = K.state_from_velocity(x[:, K.POSITION], K.velocity_enu(x))
    assert np.allclose(back, x, atol=1e-12)


def test_saturation_limits_and_achieved_accel():
    big = np.array([[0.0, 80.0, 0.0], [0.0, 0.0, 60.0], [50.0, 0.0, 0.0], [-50.0, 0.0, 0.0]])
    v = np.full(4, 25.0)
    u = K.accel_to_controls(big, v, np.zeros(4), np.zeros(4), PAR)
    s = K.saturate_controls(u, v, ENV)
    assert np.all(np.abs(s.bank_rad) <= ENV.max_bank_rad + 1e-12)
    assert np.all(s.load_factor <= ENV.max_load_factor + 1e-12)
    assert np.all(s.load_factor >= ENV.min_load_factor - 1e-12)
    assert np.all(s.thrust_n >= 0.0)
    assert np.all(s.thrust_n <= ENV.max_thrust_at(v) + 1e-12)
    achieved = K.controls_to_accel(s, v, 0.0, 0.0, PAR)
    # the forward push is limited by max thrust: a_x = (T_max - D)/m
    d = float(K.drag_n(25.0, float(s.load_factor[2]), PAR))
    assert abs(achieved[2, 0] - (float(ENV.max_thrust_at(25.0)) - d) / PAR.mass_kg) < 1e-9
    # an in-envelope command is left untouched
    ok = K.accel_to_controls(np.array([0.5, 1.0, 0.3]), 25.0, 0.0, 0.0, PAR)
    ok_s = K.saturate_controls(ok, 25.0, ENV)
    assert np.allclose(ok.as_array(), ok_s.as_array())


def test_rk4_level_turn_closes_circle():
    phi = math.radians(30.0)
    v = 25.0
    u = K.Controls(phi, 1.0 / math.cos(phi), float(K.drag_n(v, 1.0 / math.cos(phi), PAR)))
    x = _x(v=v, chi=0.0, p=(0.0, 0.0, 100.0))
    period = 2 * math.pi * v / (G * math.tan(phi))
    n = 2000
    for _ in range(n):
        x = K.rk4_step(x, u, period / n, PAR)
    assert np.linalg.norm(x[K.POSITION] - np.array([0.0, 0.0, 100.0])) < 1e-4
    assert abs(x[K.AIRSPEED_MPS] - v) < 1e-9


@pytest.mark.parametrize("bad", [
    lambda: K.rk4_step(_x(), K.Controls(0, 1, 0), 0.0, PAR),
    lambda: K.rk4_step(np.zeros(5), K.Controls(0, 1, 0), 0.1, PAR),
    lambda: K.rk4_step(_x(v=0.0), K.Controls(0, 1, 0), 0.1, PAR),
    lambda: K.accel_to_controls(np.array([np.nan, 0, 0]), 25.0, 0.0, 0.0, PAR),
    lambda: K.accel_to_controls(np.zeros(2), 25.0, 0.0, 0.0, PAR),
    lambda: K.Controls(np.nan, 1, 0),
    lambda: K.PointMassParams(mass_kg=-1, wing_area_m2=1, cd0=0.1, k_induced=0.1),
])
def test_bad_input_raises_value_error(bad):
    with pytest.raises(ValueError):
        bad()
