"""Issue 15: the navigation-error model (sitl.navigation) against its parameters (fixed seeds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.environment import EnvironmentSpec
from sitl.mavlink_surface import VehicleState
from sitl.navigation import EstimatedFlight, NavigationModel, NavParams, nav_init, nav_step, navigation_rng

DT = 1.0 / 120.0


def _run(params: NavParams, n: int, seed: int = 3, vel=(25.0, 0.0, 0.0)):
    rng = np.random.default_rng(seed)
    st = nav_init(params, rng)
    v = np.array(vel)
    err, verr, est = [], [], []
    for k in range(n):
        t = k * DT
        p_true = v * t
        p, ve = nav_step(st, t, p_true, v, rng, params)
        err.append(p - p_true)
        verr.append(ve - v)
        est.append(p)
    return np.array(err), np.array(verr), st


def test_exact_is_identity_and_draws_nothing():
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    st = nav_init(NavParams(), rng)
    p, v = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])
    pe, ve = nav_step(st, 0.5, p, v, rng, NavParams())
    assert pe is p and ve is v
    assert rng.bit_generator.state == before
    assert NavParams.from_environment(EnvironmentSpec()).exact


def test_white_noise_sigma_and_vertical_default():
    prm = NavParams.from_environment(EnvironmentSpec(gps_noise_m=1.0, gps_vel_noise_mps=0.3))
    assert prm.noise_alt_m == 1.5                         # gps_noise_alt_m < 0: 1.5 x horizontal
    e, ve, _ = _run(prm, 20000)
    # 20000 samples: the sample std is within 3 % of sigma (its relative std is 1/sqrt(2n) = 0.5 %)
    np.testing.assert_allclose(e.std(0), [1.0, 1.0, 1.5], rtol=0.03)
    np.testing.assert_allclose(ve.std(0), [0.3, 0.3, 0.3], rtol=0.03)
    assert np.all(np.abs(e.mean(0)) < 0.05)


def test_bias_constant_and_drawn_per_run():
    prm = NavParams(bias_m=2.0, drift_alt_m=3.0)
    e, _, st = _run(prm, 200)
    np.testing.assert_allclose(e, np.broadcast_to(st.bias_m, e.shape), atol=1e-9)
    biases = np.array([nav_init(prm, np.random.default_rng(s)).bias_m for s in range(4000)])
    np.testing.assert_allclose(biases.std(0), [2.0, 2.0, 3.0], rtol=0.05)


def test_random_walk_diffuses_as_sqrt_t():
    prm = NavParams(walk_mps=0.5)
    ends = np.array([_run(prm, 1201, seed=s)[0][-1] for s in range(300)])   # t = 10 s
    # std of the walk after 10 s: 0.5 sqrt(10) = 1.58 m; 300 runs x 3 axes: within 10 %
    assert abs(ends.std() - 0.5 * math.sqrt(10.0)) < 0.1 * 0.5 * math.sqrt(10.0)


def test_latency_and_rate():
    v = np.array([25.0, 0.0, 0.0])
    e, _, _ = _run(NavParams(lag_s=0.1), 600)
    # the reported position lags the truth by v * lag = 2.5 m (after the first 0.1 s)
    np.testing.assert_allclose(e[60:, 0], -2.5, atol=1e-9)
    # 5 Hz fixes, dead-reckoned in between: exact at constant velocity without noise ...
    e, _, st = _run(NavParams(hz=5.0), 600)
    np.testing.assert_allclose(e, 0.0, atol=1e-9)
    assert st.next_fix_n == 25                            # 5 s x 5 Hz fixes (t = 0 ... 4.8 s) + 1
    # ... and the noise changes only at the fixes: 5 Hz -> 24 distinct errors in 4.8 s (+1)
    e, _, _ = _run(NavParams(hz=5.0, noise_m=1.0), 577)
    assert len(np.unique(np.round(e[:, 1], 12))) == 25


def test_filter_reduces_noise_without_lag():
    tau = 1.0
    raw, _, _ = _run(NavParams(noise_m=1.0, hz=10.0), 12000)
    flt, _, _ = _run(NavParams(noise_m=1.0, hz=10.0, tau_s=tau), 12000)
    a = 1.0 - math.exp(-0.1 / tau)
    # complementary filter on a constant-velocity track: no bias (lag), noise down by ~sqrt(a / (2 - a))
    assert abs(flt[1200:, 1].mean()) < 0.05
    ratio = flt[1200:, 1].std() / raw[1200:, 1].std()
    assert ratio < 0.5 and ratio > 0.5 * math.sqrt(a / (2 - a)), ratio


def test_seed_scheme_and_flight_wrapper():
    a = navigation_rng(123).standard_normal(3)
    b = navigation_rng(123).standard_normal(3)
    c = navigation_rng(124).standard_normal(3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)

    class Inner:
        dt_s = DT

        def __init__(self):
            self.k = 0
            self._vs = VehicleState
        def state(self):
            return self._vs(np.array([25.0 * self.k * DT, 0.0, 100.0]), np.array([25.0, 0.0, 0.0]), 0.0, 0.0, 1.0)
        def step(self, target):
            self.k += 1
    inner = Inner()
    fl = EstimatedFlight(inner, NavigationModel(NavParams(lag_s=0.5), np.random.default_rng(0)))
    for _ in range(240):
        fl.step(None)
    assert fl.state().position_enu_m[0] == pytest.approx(fl.true_state().position_enu_m[0] - 12.5)
    assert fl.state().yaw_rad == 1.0                        # attitude passes through


@pytest.mark.parametrize("params", [NavParams(noise_m=1.0, noise_alt_m=1.5, hz=5.0),
                                    NavParams(noise_m=1.0, walk_mps=0.1, bias_m=0.5, hz=7.0, tau_s=2.0),
                                    NavParams(noise_m=1.0, hz=5.0, lag_s=0.2), NavParams(noise_m=0.5)])
def test_estimated_flight_dead_reckoning_path_is_bit_identical_to_nav_step(params):
    """EstimatedFlight skips nav_step between fixes (no lag): the same numbers, draw for draw."""
    class Inner:
        dt_s = DT

        def __init__(self):
            self.k = 0

        def state(self):
            t = self.k * DT
            return VehicleState(np.array([25.0 * t, 3.0 * np.sin(t), 100.0]), np.array([25.0, 3.0 * np.cos(t), 0.0]),
                                0.1, 0.0, 1.0)

        def step(self, target):
            self.k += 1
    inner = Inner()
    fl = EstimatedFlight(inner, NavigationModel(params, navigation_rng(7)))
    ref_rng = navigation_rng(7)
    ref = nav_init(params, ref_rng)
    for k in range(600):
        st = inner.state()
        p, v = nav_step(ref, k * DT, st.position_enu_m, st.velocity_enu_mps, ref_rng, params)
        got = fl.state()
        assert np.array_equal(got.position_enu_m, p) and np.array_equal(got.velocity_enu_mps, v), k
        assert got.yaw_rad == 1.0 and got.roll_rad == 0.1
        fl.step(None)
