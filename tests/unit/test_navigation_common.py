"""Issue 15: formation-correlated GNSS errors (sitl/navigation.py, [environment] gps_common_fraction)."""

import numpy as np
import pytest

from companion import seeds
from companion.environment import EnvironmentSpec
from companion.pipeline.nav_cov import nav_sensor_cov_m2
from companion.scenario import load_scenario
from sitl.mavlink_surface import VehicleState
from sitl.navigation import (EstimatedFlight, NavigationModel, NavParams, common_fix_draws, nav_step, navigation_rng,
                             split_params)

GPS = dict(gps_noise_m=1.0, gps_walk_mps=0.05, gps_bias_m=0.5, gps_vel_noise_mps=0.1, gps_hz=5.0)


def _errors(env, uav_seed, mission_seed, n_fix=4000, steps_per_fix=1):
    m = NavigationModel(NavParams.from_environment(env), navigation_rng(uav_seed), mission_seed)
    out = []
    dt = 0.2 / steps_per_fix
    for k in range(n_fix * steps_per_fix):
        p, v = m.estimate(k * dt, np.zeros(3), np.zeros(3))
        if k % steps_per_fix == 0:
            out.append(np.concatenate([p, v]))
    return np.array(out)


def test_zero_fraction_is_the_independent_model_bit_for_bit():
    env = EnvironmentSpec(**GPS)
    assert env.gps_common_fraction == 0.0
    a = _errors(env, 11, None, 500)
    b = _errors(env, 11, 7, 500)       # a mission seed changes nothing at f = 0
    assert np.array_equal(a, b)
    own, common = split_params(NavParams.from_environment(env))
    assert common is None and own == NavParams.from_environment(env)


def test_common_fraction_correlates_uavs_and_keeps_each_sigma():
    env = EnvironmentSpec(gps_noise_m=1.0, gps_hz=5.0, gps_common_fraction=0.9)
    a = _errors(env, 11, 3)
    b = _errors(env, 12, 3)
    for ax in (0, 1):
        # per-UAV 1 sigma unchanged (4000 fixes: std of the std estimate ~1.1 %)
        assert np.std(a[:, ax]) == pytest.approx(1.0, rel=0.06)
        assert np.corrcoef(a[:, ax], b[:, ax])[0, 1] == pytest.approx(0.9, abs=0.02)
        # the difference of two UAVs: 2 (1 - f) of one variance
        assert np.std(a[:, ax] - b[:, ax]) == pytest.approx(np.sqrt(0.2), rel=0.06)
    c = _errors(env, 11, 4)           # another mission: another common error
    assert np.corrcoef(a[:, 0], c[:, 0])[0, 1] < 0.5


def test_common_error_does_not_depend_on_the_callers_step():
    env = EnvironmentSpec(gps_noise_m=1.0, gps_walk_mps=0.1, gps_bias_m=0.3, gps_hz=5.0, gps_common_fraction=1.0)
    a = _errors(env, 11, 5, 300, steps_per_fix=1)
    b = _errors(env, 12, 5, 300, steps_per_fix=24)      # 120 Hz physics against 5 Hz
    assert np.allclose(a[:, :3], b[:, :3], atol=1e-12)    # f = 1: every UAV the same error


def test_common_fraction_needs_a_fix_grid_and_the_mission_seed():
    with pytest.raises(ValueError, match="gps_common_fraction"):
        EnvironmentSpec(gps_noise_m=1.0, gps_common_fraction=0.5)
    with pytest.raises(ValueError, match="gps_common_fraction"):
        EnvironmentSpec(gps_noise_m=1.0, gps_hz=5.0, gps_common_fraction=1.5)
    env = EnvironmentSpec(gps_noise_m=1.0, gps_hz=5.0, gps_common_fraction=0.5)
    with pytest.raises(ValueError, match="mission seed"):
        NavigationModel(NavParams.from_environment(env), navigation_rng(1), None)
    assert "navigation-common" in seeds.TAGS


def test_navigation_covariance_of_the_fix():
    scn = load_scenario("fixedwing")
    assert nav_sensor_cov_m2(scn.sensing, scn.environment) is None            # calm: unchanged
    w = load_scenario("fixedwing_wind")
    cov = nav_sensor_cov_m2(w.sensing, w.environment)
    f = w.environment.gps_common_fraction
    assert f == 0.9
    assert np.allclose(cov, np.diag([1 - f, 1 - f, (1 - f) * 1.5 ** 2]))   # per-UAV part only, 1.5x vertical
    import dataclasses
    s = dataclasses.replace(w.sensing, nav_sigma_m=0.0)
    assert nav_sensor_cov_m2(s, w.environment) is None
    s = dataclasses.replace(w.sensing, nav_sigma_m=2.0)
    assert np.allclose(nav_sensor_cov_m2(s, w.environment), 4.0 * np.eye(3))


def test_fix_covariance_with_the_navigation_term_is_consistent():
    """Sensor positions reported with N(0, Sigma) errors: with ``sensor_pos_cov = Sigma`` the fix's
    position NEES averages ~3 (3 dof); without it the covariance is far too small (the session-5 bug)."""
    from companion.fusion import formation_crlb as fc
    from companion.pipeline.track import fuse_groups
    from companion.records import RangeDopplerReport
    w = load_scenario("fixedwing_wind")
    cov = nav_sensor_cov_m2(w.sensing, w.environment)
    rng = np.random.default_rng(5)
    ang = np.arange(5) * 2 * np.pi / 5
    u = np.stack([20 * np.cos(ang), 20 * np.sin(ang), 100 + np.array([0, 1.5, -1.5, 1.5, -1.5])], axis=1)
    ud = np.tile([25.0, 0.0, 0.0], (5, 1))
    s, sd = np.array([60.0, 5.0, 100.5]), np.array([-3.0, 0.0, 0.0])
    r, rd = fc.ranges_and_rates(s, sd, u, ud)
    nees = {True: [], False: []}
    for _ in range(300):
        un = u + rng.standard_normal((5, 3)) * np.sqrt(np.diag(cov))
        reps = [RangeDopplerReport(uav_id=i + 1, time_s=0.0, range_m=float(r[i] + rng.normal() * 1e-3),
                                   range_rate_mps=float(rd[i] + rng.normal() * 1e-3), range_var_m2=1e-6,
                                   range_rate_var_m2ps2=1e-6, snr_db=20.0, sensor_position_enu_m=un[i],
                                   sensor_velocity_enu_mps=ud[i]) for i in range(5)]
        for with_nav in (True, False):
            fixes, _ = fuse_groups({0: reps}, (), 0.0, w.sensing, 1, cov if with_nav else None)
            if 0 in fixes:
                e = fixes[0].position_enu_m - s
                P = fixes[0].covariance[:3, :3]
                nees[with_nav].append(float(e @ np.linalg.solve(P, e)))
    assert len(nees[True]) > 250
    assert 2.0 < np.mean(nees[True]) < 4.5
    assert np.mean(nees[False]) > 100.0


def test_common_fix_draws_are_the_seed_streams_numbers():
    """The fast construction of fix n's generator draws exactly seeds.stream(seed, "navigation-common", n + 1)'s
    first three [3] normals (issue 15 RTF: no change of any record)."""
    for seed in (0, 7, 2**31 - 2):
        for n in (0, 1, 2, 99, 12345):
            g = seeds.stream(seed, "navigation-common", n + 1)
            want = (g.standard_normal(3), g.standard_normal(3), g.standard_normal(3))
            got = common_fix_draws(seed, n)
            assert all(np.array_equal(a, b) for a, b in zip(got, want)), (seed, n)


def test_estimated_flight_with_the_common_error_is_bit_identical_to_nav_step():
    """EstimatedFlight's float dead reckoning with f > 0 gives nav_step's numbers, draw for draw."""
    dt = 1.0 / 120.0
    params = NavParams.from_environment(EnvironmentSpec(**GPS, gps_common_fraction=0.9))

    class Inner:
        dt_s = dt

        def __init__(self):
            self.k = 0

        def state(self):
            t = self.k * dt
            return VehicleState(np.array([25.0 * t, 3.0 * np.sin(t), 100.0 + 0.1 * t]),
                                np.array([25.0, 3.0 * np.cos(t), 0.1]), 0.1, 0.0, 1.0)

        def step(self, target):
            self.k += 1
    inner = Inner()
    fl = EstimatedFlight(inner, NavigationModel(params, navigation_rng(7), 3))
    ref_model = NavigationModel(params, navigation_rng(7), 3)
    for k in range(900):
        st = inner.state()
        p, v = nav_step(ref_model.state, k * dt, st.position_enu_m, st.velocity_enu_mps, ref_model.rng,
                        ref_model.params)
        got = fl.state()
        assert got.position_enu_m.tobytes() == np.asarray(p).tobytes(), k
        assert np.array_equal(got.velocity_enu_mps, v), k
        fl.step(None)
