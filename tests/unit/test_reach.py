"""Envelope-aware avoidance (companion.guidance.reach, nhsf_step(reach=...)): closed forms and properties."""

import math

import numpy as np
import pytest

from companion.constants import GRAVITY_MPS2
from companion.guidance.nhsf import ReachModel, closest_approach, nhsf_step
from companion.guidance.reach import keep_speed, lateral_accel_limit, path_closest_approach, predict_path


def test_lateral_accel_limit_closed_form():
    # 45 deg bank: g tan 45 = g; load factor 2.5 allows g sqrt(5.25) = 2.29 g, so the bank binds
    assert lateral_accel_limit(math.radians(45), 2.5) == pytest.approx(GRAVITY_MPS2, rel=1e-12)
    # 70 deg bank with n_max 2: the load factor binds, g sqrt(3)
    assert lateral_accel_limit(math.radians(70), 2.0) == pytest.approx(GRAVITY_MPS2 * math.sqrt(3), rel=1e-12)
    with pytest.raises(ValueError):
        lateral_accel_limit(math.pi / 2, 2.0)
    with pytest.raises(ValueError):
        lateral_accel_limit(0.5, 0.9)


def test_predict_path_straight_when_command_equals_velocity():
    p = np.array([[0.0, 0.0, 100.0], [10.0, 5.0, 90.0]])
    v = np.array([[25.0, 0.0, 0.0], [0.0, 20.0, 1.0]])
    path = predict_path(p, v, v, horizon_s=3.0, response_s=1.0, max_accel_mps2=9.8, step_s=0.25)
    t = np.arange(13) * 0.25
    np.testing.assert_allclose(path, p[:, None, :] + t[None, :, None] * v[:, None, :], atol=1e-12)


def test_predict_path_first_order_response_matches_the_exponential():
    # unsaturated first-order response: lateral velocity 1 - exp(-t/tau) (Euler, step 1 ms, to 1e-3)
    p = np.zeros((1, 3))
    v = np.array([[25.0, 0.0, 0.0]])
    c = np.array([[25.0, 1.0, 0.0]])
    path = predict_path(p, v, c, horizon_s=2.0, response_s=0.5, max_accel_mps2=100.0, step_s=1e-3)
    t = 2.0
    y_exact = t - 0.5 * (1.0 - math.exp(-t / 0.5))      # integral of 1 - exp(-t/tau)
    assert path[0, -1, 1] == pytest.approx(y_exact, abs=2e-3)


def test_predict_path_respects_the_acceleration_limit_and_delay():
    p = np.zeros((1, 3))
    v = np.array([[25.0, 0.0, 0.0]])
    c = np.array([[25.0, 25.0, 0.0]])            # a 45 deg step: saturates a 2 m/s^2 limit
    step = 0.01
    path = predict_path(p, v, c, horizon_s=3.0, response_s=0.1, max_accel_mps2=2.0, delay_s=1.0, step_s=step)
    vel = np.diff(path[0], axis=0) / step
    acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) / step
    assert acc.max() <= 2.0 + 1e-9
    # nothing happens during the dead time
    assert np.all(np.abs(path[0, : int(1.0 / step), 1]) < 1e-12)
    # after it, the lateral displacement is at most a t (t + step) / 2 (a t^2 / 2 plus the Euler step)
    assert path[0, -1, 1] <= 0.5 * 2.0 * 2.0 * (2.0 + step) + 1e-9


def test_path_closest_approach_matches_the_straight_line_closed_form():
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.normal(0, 50, (4, 3))
        v = rng.normal(0, 20, (4, 3))
        s = rng.normal(0, 50, 3)
        sd = rng.normal(0, 5, 3)
        path = predict_path(p, v, v, horizon_s=4.0, response_s=1.0, max_accel_mps2=5.0)
        d, t = path_closest_approach(path, s, sd)
        d_ref, t_ref = closest_approach(p - s, v - sd, 4.0)
        np.testing.assert_allclose(d, d_ref, atol=1e-9)
        np.testing.assert_allclose(t, t_ref, atol=1e-9)


def test_keep_speed():
    v = np.array([[3.0, 4.0, 0.0], [30.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out = keep_speed(v, 20.0)
    np.testing.assert_allclose(np.linalg.norm(out[0]), 20.0)
    np.testing.assert_allclose(out[0] / 20.0, v[0] / 5.0)
    np.testing.assert_allclose(out[1], v[1])
    np.testing.assert_allclose(out[2], 0.0)


REACH = ReachModel(response_s=1.0, max_accel_mps2=GRAVITY_MPS2, delay_s=0.5, min_speed_mps=21.0)


def test_envelope_trigger_fires_where_the_straight_line_trigger_does_not():
    # the UAV flies straight at an obstacle 30 m ahead; its path-following command already points
    # 35 deg away, so the straight line on the command clears the 5 m sphere; but the aircraft
    # needs time to turn and passes within it: only the envelope-aware trigger sees it
    pos = np.array([[0.0, 0.0, 100.0]])
    vel = np.array([[25.0, 0.0, 0.0]])
    cmd = 25.0 * np.array([[math.cos(math.radians(35)), math.sin(math.radians(35)), 0.0]])
    s, sd = np.array([30.0, 0.0, 100.0]), np.zeros(3)
    kw = dict(safety_radius_m=5.0, gain_per_s=1.0, dt_s=0.5, horizon_s=4.0)
    plain = nhsf_step(cmd, np.zeros((1, 3)), pos, s, sd, **kw)
    env = nhsf_step(cmd, np.zeros((1, 3)), pos, s, sd, vel_enu_mps=vel, reach=REACH, **kw)
    assert not plain.triggered[0] and plain.predicted_min_distance_m[0] > 5.0
    assert env.triggered[0] and env.predicted_min_distance_m[0] < 5.0
    # the command is not slower than the aircraft's lowest speed
    assert np.linalg.norm(env.velocity_enu_mps[0]) >= REACH.min_speed_mps - 1e-9


def test_envelope_command_keeps_the_side_the_aircraft_turns_to():
    # obstacle dead ahead; the aircraft already moves to the left (+y), the path command points
    # slightly right: the plain cone edge picks the right tangent, the envelope one keeps the left
    pos = np.array([[0.0, 0.0, 100.0]])
    vel = np.array([[24.0, 6.0, 0.0]])
    cmd = np.array([[25.0, -0.5, 0.0]])
    s, sd = np.array([60.0, 0.0, 100.0]), np.zeros(3)
    kw = dict(safety_radius_m=8.0, gain_per_s=1.0, dt_s=0.5, horizon_s=4.0)
    plain = nhsf_step(cmd, np.zeros((1, 3)), pos, s, sd, **kw)
    env = nhsf_step(cmd, np.zeros((1, 3)), pos, s, sd, vel_enu_mps=vel, reach=REACH, **kw)
    assert plain.triggered[0] and env.triggered[0]
    assert plain.velocity_enu_mps[0, 1] < 0.0 < env.velocity_enu_mps[0, 1]


def test_reach_needs_the_velocity():
    with pytest.raises(ValueError, match="vel_enu_mps"):
        nhsf_step(np.zeros((1, 3)) + [25, 0, 0], np.zeros((1, 3)), np.zeros((1, 3)), np.array([50.0, 0, 0]),
                  np.zeros(3), safety_radius_m=5.0, gain_per_s=1.0, dt_s=0.5, reach=REACH)
