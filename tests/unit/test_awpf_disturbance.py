"""Disturbed fixedwing training environment and its held-out evaluation (issue 15 item 3)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.awpf import disturbed_eval as DE
from companion.awpf.disturbance import DisturbanceSpec, gust_step
from companion.awpf.disturbed_env import DisturbedAwpfEnv
from companion.awpf.env import AwpfEnv
from companion.awpf.train import DdpgConfig, train

CALM = DisturbanceSpec(wind_speed_mps=(0, 0), turbulence_scale=(0, 0), gps_bias_m=(0, 0), gps_noise_m=(0, 0),
                       vel_noise_mps=(0, 0), loop_tau_s=(1.0, 1.0), command_delay_s=(0, 0), gps_hz=10.0)


def _fly(env, n, seed=3):
    obs, _ = env.reset(seed=seed)
    traj, e = [], []
    for _ in range(n):
        a = (env._vft(env.t_s + env.lookahead_s) - env.dyn.pos[0]) / 2.0   # analytic law on truth
        obs, r, term, trunc, info = env.step(a)
        traj.append(env.dyn.pos[0].copy())
        e.append(info["e_d_m"])
    return np.array(traj), obs, np.array(e)


def test_zero_disturbance_is_the_calm_environment():
    """All ranges zero, fixes every cycle, tau 1 s: the same trajectory and observation as AwpfEnv."""
    t0, o0, _ = _fly(AwpfEnv("awpf", "fixedwing", episode_s=20.0), 150)
    t1, o1, _ = _fly(DisturbedAwpfEnv("awpf", CALM, episode_s=20.0), 150)
    np.testing.assert_allclose(t1, t0, atol=1e-9)
    np.testing.assert_allclose(o1, o0, atol=1e-6)


def test_gust_is_stationary_gauss_markov():
    """Variance sigma^2 (+-8 %) and autocorrelation exp(-1) at lag tau (+-0.05), 100 000 steps."""
    rng = np.random.default_rng(0)
    sig, tau, dt = np.array([2.0]), np.array([4.0]), 0.1
    g = sig * rng.normal(size=1)
    xs = np.empty(100_000)
    for k in range(xs.size):
        g = gust_step(g, sig, tau, dt, rng.normal(size=1))
        xs[k] = g[0]
    assert abs(xs.var() / 4.0 - 1.0) < 0.08
    lag = int(tau[0] / dt)
    rho = np.corrcoef(xs[:-lag], xs[lag:])[0, 1]
    assert abs(rho - np.exp(-1.0)) < 0.05


def test_steady_wind_moves_the_aircraft_and_the_air_mass_leader():
    """6 m/s wind only: ground velocity = air velocity + wind, and the analytic law still holds the
    air-mass leader's slot (calm: 0.03 m) to under 0.5 m in the last 10 s."""
    spec = DisturbanceSpec(wind_speed_mps=(6, 6), turbulence_scale=(0, 0), gps_bias_m=(0, 0), gps_noise_m=(0, 0),
                           vel_noise_mps=(0, 0), loop_tau_s=(1.0, 1.0), command_delay_s=(0, 0), gps_hz=10.0)
    env = DisturbedAwpfEnv("awpf", spec, episode_s=60.0)
    _, _, e = _fly(env, 600)
    w = env.dyn.draw.wind_enu_mps
    assert abs(np.linalg.norm(w) - 6.0) < 1e-9
    np.testing.assert_allclose(env.dyn.vel - env.dyn.inner.vel, w[None], atol=1e-12)
    assert np.mean(e[-100:]) < 0.5


def test_same_seed_same_disturbance_whatever_the_actions():
    """The pairing of the held-out evaluation: a reset seed fixes the draw and the gust/noise sequences."""
    env = DisturbedAwpfEnv("awpf", episode_s=20.0)
    out = []
    for scale in (0.0, 1.0):
        env.reset(seed=11)
        d = env.dyn.draw
        for _ in range(50):
            env.step(env.path.velocity(env.t_s) * (1.0 + scale * 0.1))
        out.append((d, env.dyn.gust.copy()))
    for f in ("wind_enu_mps", "gust_sigma_mps", "gps_bias_m", "gps_noise_m", "loop_tau_s", "delay_steps"):
        np.testing.assert_array_equal(getattr(out[0][0], f), getattr(out[1][0], f))
    np.testing.assert_array_equal(out[0][1], out[1][1])


def test_estimate_differs_from_truth_by_the_stated_noise():
    spec = DisturbanceSpec(wind_speed_mps=(0, 0), turbulence_scale=(0, 0), gps_bias_m=(0, 0), gps_noise_m=(1, 1),
                           vel_noise_mps=(0, 0), loop_tau_s=(1.0, 1.0), command_delay_s=(0, 0), gps_hz=10.0)
    env = DisturbedAwpfEnv("awpf", spec, episode_s=60.0)
    env.reset(seed=5)
    err = []
    for _ in range(500):
        env.step(env.path.velocity(env.t_s))
        err.append(env.dyn.est[0][0] - env.dyn.pos[0])
    sd = np.std(np.array(err), axis=0)
    assert np.all(np.abs(sd - 1.0) < 0.15)


def test_spec_rejects_bad_ranges():
    with pytest.raises(ValueError, match="wind_speed_mps"):
        DisturbanceSpec(wind_speed_mps=(3, 1))
    with pytest.raises(ValueError, match="loop_tau_s"):
        DisturbanceSpec(loop_tau_s=(0, 1))


def test_default_config_is_calm_and_disturbance_needs_fixedwing(tmp_path):
    assert DdpgConfig().disturbance is None
    with pytest.raises(ValueError, match="disturbance"):
        train(DdpgConfig(dynamics="paper", disturbance="fixedwing_wind", episodes=1, out_dir=str(tmp_path),
                         progress=False))


def test_intervals_and_paired_test():
    iv = DE.t_interval([1.0, 2.0, 3.0])
    assert iv.mean == pytest.approx(2.0) and iv.half_width == pytest.approx(4.303 * 1.0 / np.sqrt(3), rel=1e-3)
    a = np.array([1.0, 1.1, 0.9, 1.2, 1.0, 0.95])
    r = DE.paired_test(a, a + 0.5 + np.array([0.01, -0.02, 0.0, 0.02, -0.01, 0.005]))
    assert r.diff.mean == pytest.approx(-0.5, abs=0.01) and r.a_better == 6 and r.p_t < 1e-6
