"""AWPF environments: Gymnasium checker, the 13-vector, dynamics limits, paths and VFTs."""

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from companion.awpf import paths as P
from companion.awpf.env import PAPER_MAX_SPEED_MPS, AwpfEnv, FormationEnv
from companion.awpf.observation import (ED_SCALE_M, OBS_CHI, OBS_ED, OBS_EV, OBS_GAMMA, OBS_POS, OBS_VEL,
                                        OBS_VFT, POS_SCALE_M, VEL_SCALE_MPS, observation)


def _check(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker only *recommends* [-1, 1] action boxes
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("variant", ["awpf", "fwpf-d", "fwpf-dv"])
def test_single_env_passes_checker_paper(variant):
    _check(AwpfEnv(variant, "paper"))


def test_fixedwing_env_passes_checker():
    _check(AwpfEnv("awpf", "fixedwing", episode_s=5.0))


def test_formation_env_passes_checker():
    _check(FormationEnv(5, episode_s=10.0))


def test_observation_is_the_papers_13_vector():
    pos, vel, vft, lv = np.array([100.0, -50.0, 30.0]), np.array([3.0, 4.0, 0.0]), np.array([110.0, -50.0, 30.0]), \
        np.array([3.0, 4.0, 12.0])
    o = observation(pos, vel, vft, lv)
    assert o.shape == (13,) and o.dtype == np.float32
    np.testing.assert_allclose(o[OBS_POS], pos / POS_SCALE_M, rtol=1e-6)
    assert o[OBS_CHI] == pytest.approx(np.arctan2(4, 3) / np.pi, rel=1e-6)
    assert o[OBS_GAMMA] == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_allclose(o[OBS_VEL], vel / VEL_SCALE_MPS, rtol=1e-6)
    np.testing.assert_allclose(o[OBS_VFT], vft / POS_SCALE_M, rtol=1e-6)
    assert o[OBS_ED] == pytest.approx(10.0 / ED_SCALE_M, rel=1e-6)
    assert o[OBS_EV] == pytest.approx(12.0 / VEL_SCALE_MPS, rel=1e-6)


def test_paper_env_starts_at_rest_and_clips_speed():
    env = AwpfEnv("awpf", "paper")
    obs, info = env.reset(seed=3)
    assert np.all(obs[OBS_VEL] == 0.0)
    p0 = env.dyn.pos[0].copy()
    _, r, term, trunc, info = env.step(np.array([78.0, 78.0, 78.0], dtype=np.float32))
    assert info["speed_mps"] == pytest.approx(PAPER_MAX_SPEED_MPS, rel=1e-9)
    assert np.linalg.norm(env.dyn.pos[0] - p0) == pytest.approx(78.0, rel=1e-9)   # 1 s cycle
    assert info["saturations"] == 1
    # reward is eq. (19) on the errors after the step
    assert r == pytest.approx(-(info["e_d_m"] / (info["e_d_m"] + 40)) * info["e_d_m"]
                              - (40 / (info["e_d_m"] + 40)) * info["e_v_mps"])


def test_paper_deadbeat_command_follows_exactly():
    # with the 1 s look-ahead VFT option the command (u_ie(k+1) - u(k)) / dt is exact (known optimum)
    env = AwpfEnv("awpf", "paper", episode_s=30.0, lookahead_s=1.0)
    obs, _ = env.reset(seed=5)
    errs = []
    for _ in range(30):
        cmd = (obs[OBS_VFT] - obs[OBS_POS]).astype(np.float64) * POS_SCALE_M / env.dt_s
        obs, _, _, _, info = env.step(cmd)
        errs.append(info["e_d_m"])
    assert max(errs[5:]) < 1e-3


def test_paper_velocity_lag_closed_form():
    from companion.awpf.env import PaperDynamics
    d = PaperDynamics(tau_s=1.0)
    d.reset(np.zeros(3), np.zeros(3))
    d.step(np.array([10.0, 0.0, 0.0]))
    # v(1) = 10 (1 - e^-1), x(1) = 10 (1 - (1 - e^-1)) = 10 e^-1
    assert d.vel[0, 0] == pytest.approx(10 * (1 - np.exp(-1)))
    assert d.pos[0, 0] == pytest.approx(10 * np.exp(-1))


def test_fixedwing_never_outside_envelope_under_random_commands(rng):
    env = AwpfEnv("awpf", "fixedwing", episode_s=20.0)
    env.reset(seed=1)
    e = env.dyn.env
    for _ in range(env.max_steps):
        env.step(rng.uniform(-1, 1, 3) * 60.0)   # far outside the envelope on purpose
    d = env.dyn
    assert d.saturations > 0
    assert d.max_abs_bank_rad <= e.max_bank_rad + 1e-12
    assert d.max_load_factor <= e.max_load_factor + 1e-12
    assert d.min_load_factor >= e.min_load_factor - 1e-12
    assert d.max_thrust_n <= e.max_thrust_n + 1e-9
    assert d.min_airspeed_mps >= e.stall_speed_mps


def test_vft_eq10_12_hand_point():
    q = P.vft_positions([100.0, 100.0, 50.0], [0.0, np.pi / 2], 20.0)
    a = np.pi / 4
    np.testing.assert_allclose(q[0], [100 + 20 * np.cos(a), 100 + 20 * np.sin(a), 50.0])
    np.testing.assert_allclose(q[1], [100 + 20 * np.cos(a + np.pi / 2), 100 + 20 * np.sin(a + np.pi / 2), 50.0])


def test_random_path_seeded_smooth_and_bounded():
    a = P.random_path(np.random.default_rng(7), 100.0)
    b = P.random_path(np.random.default_rng(7), 100.0)
    np.testing.assert_array_equal(a.pos_enu_m, b.pos_enu_m)
    speed = np.linalg.norm(a.vel_enu_mps, axis=1)
    assert speed.min() >= 12.0 - 1e-9 and speed.max() <= 20.0 + 1e-9
    acc = np.diff(a.vel_enu_mps, axis=0) / a.dt_s
    assert np.max(np.linalg.norm(acc, axis=1)) < 1.0          # lateral <= 0.6 m/s^2 plus the speed/climb terms
    # positions integrate the velocities (trapezoid): finite difference matches within 1 mm/s
    fd = np.diff(a.pos_enu_m, axis=0) / a.dt_s
    np.testing.assert_allclose(fd, 0.5 * (a.vel_enu_mps[1:] + a.vel_enu_mps[:-1]), atol=1e-9)


@pytest.mark.parametrize("bad", [{"variant": "nope"}, {"dynamics": "rotor"}, {"episode_s": 0.1}])
def test_bad_env_arguments_raise(bad):
    kw = {"variant": "awpf", "dynamics": "paper", "episode_s": 10.0} | bad
    with pytest.raises(ValueError):
        AwpfEnv(**kw)
