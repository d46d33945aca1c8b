"""Second-session additions: all-heading paths, the public training observation, residual / shared actors,
n-step targets, and convergence on the evaluation return."""

import numpy as np
import pytest
import torch

from companion.awpf import evaluate as E
from companion.awpf import paths as P
from companion.awpf import policy as pol
from companion.awpf.env import AwpfEnv, FormationEnv
from companion.awpf.networks import Actor, Critic
from companion.awpf.observation import OBS_POS, OBS_VEL, OBS_VFT, POS_SCALE_M, VEL_SCALE_MPS, training_observation
from companion.awpf.train import save_actor


def test_any_heading_paths_cover_all_tracks_and_avoid_the_origin():
    rng = np.random.default_rng(3)
    chis = []
    for _ in range(200):
        p = P.random_path_any_heading(rng, 60.0)
        assert np.min(np.hypot(p.pos_enu_m[:, 0], p.pos_enu_m[:, 1])) >= P.ANY_HEADING_MIN_RADIUS_M
        chis.append(np.arctan2(p.vel_enu_mps[0, 1], p.vel_enu_mps[0, 0]))
    counts, _ = np.histogram(chis, bins=8, range=(-np.pi, np.pi))
    # uniform over 8 octants: 25 expected per bin; every octant is populated (binomial p(<8) ~ 1e-5 each)
    assert counts.min() >= 8, counts


def test_training_observation_is_the_envs_observation():
    env = AwpfEnv("awpf", "paper", episode_s=20.0)   # look-ahead 1 s
    obs, _ = env.reset(seed=11)
    for _ in range(5):
        obs, *_ = env.step(np.array([10.0, -3.0, 1.0]))
    t = env.t_s
    o = training_observation(env.dyn.pos, env.dyn.vel, env._vft(t)[None], env._vft(t + env.lookahead_s)[None],
                             env.path.velocity(t))
    np.testing.assert_array_equal(o[0], obs)


def test_training_observation_rejects_bad_shapes():
    with pytest.raises(ValueError, match="vel_enu_mps"):
        training_observation(np.zeros((2, 3)), np.zeros((3, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(3))


def _reach_obs(n=1):
    rng = np.random.default_rng(0)
    pos = rng.uniform(-500, 500, (n, 3))
    vel = rng.uniform(-20, 20, (n, 3))
    vft = pos + rng.uniform(-10, 10, (n, 3))
    return pos, vel, vft, training_observation(pos, vel, vft, vft, np.zeros(3))


def test_residual_actor_zero_residual_is_its_base():
    pos, vel, vft, obs = _reach_obs(4)
    a = Actor(13, 3, [-78.0] * 3, [78.0] * 3, (8,), residual_mps=5.0, final_init=0.0, base="reach", base_horizon_s=2.0)
    with torch.no_grad():
        out = a(torch.as_tensor(obs)).numpy()
    # float32 observation: positions / 1000 m carry ~1e-4 m resolution at 500 m
    np.testing.assert_allclose(out, (vft - pos) / 2.0, atol=2e-3)
    b = Actor(13, 3, [-78.0] * 3, [78.0] * 3, (8,), residual_mps=5.0, final_init=0.0, base="velocity")
    with torch.no_grad():
        np.testing.assert_allclose(b(torch.as_tensor(obs)).numpy(), vel, atol=1e-4)
    # the residual is bounded by residual_mps and the output by the action box
    c = Actor(13, 3, [-30.0] * 3, [30.0] * 3, (8,), residual_mps=5.0, base="velocity")
    with torch.no_grad():
        for p in c.net.parameters():
            p.mul_(100.0)
        out = c(torch.as_tensor(obs)).numpy()
    assert np.all(np.abs(out - np.clip(vel, -30, 30)) <= 5.0 + 1e-4) and np.all(np.abs(out) <= 30.0 + 1e-5)


def test_residual_actor_round_trips_through_the_loader(tmp_path):
    a = Actor(13, 3, [-34.7] * 3, [34.7] * 3, (8, 8), residual_mps=4.0, base="reach", base_horizon_s=2.0)
    f = tmp_path / "a.pt"
    save_actor(a, f, {"variant": "awpf", "dynamics": "fixedwing", "seed": 0, "episodes": 1})
    b = pol.load_actor_file(f)
    assert (b.residual_mps, b.base, b.base_horizon_s) == (4.0, "reach", 2.0)
    obs = torch.as_tensor(_reach_obs(3)[3])
    with torch.no_grad():
        torch.testing.assert_close(a(obs), b(obs))


def test_shared_actor_acts_per_uav_block():
    a = Actor(39, 9, [-78.0] * 9, [78.0] * 9, (8,), shared=True)
    single = Actor(13, 3, [-78.0] * 3, [78.0] * 3, (8,))
    single.net.load_state_dict(a.net.state_dict())
    obs = torch.as_tensor(np.concatenate([_reach_obs(3)[3][i] for i in range(3)])[None])
    with torch.no_grad():
        joint = a(obs).numpy().reshape(3, 3)
        per = np.stack([single(obs[:, 13 * i:13 * (i + 1)]).numpy()[0] for i in range(3)])
    np.testing.assert_allclose(joint, per, rtol=1e-6, atol=1e-6)
    Critic(39, 9, [-78.0] * 9, [78.0] * 9, (8,), residual_mps=3.0, miss_feature=True)(obs, torch.zeros(1, 9))


def test_formation_guard_per_uav():
    env = FormationEnv(3, episode_s=50.0)
    env.reset(seed=2)
    cmd = np.zeros(9)
    cmd[0] = -78.0      # UAV 0 flies away at full speed, the others hover
    trunc, k = False, 0
    while not trunc:
        _, _, _, trunc, info = env.step(cmd)
        k += 1
    assert np.max(info["e_d_m"]) > env.max_error_m and np.mean(info["e_d_m"]) < env.max_error_m
    assert k < env.max_steps


def test_convergence_on_evaluation_returns_hand_points():
    # evaluations every 5 episodes; settles at -10 from the 4th evaluation (episode 20) on
    ep = np.arange(5, 105, 5)
    r = np.array([-100.0, -50.0, -20.0] + [-10.0] * 17)
    # window 10: moving averages of windows starting at index 0..10; the first within 5 % of -10 is the
    # window starting at index 3 (all -10): its last evaluation is index 12 -> episode 65
    assert E.episodes_to_convergence_eval(ep, r) == 65
    assert E.episodes_to_convergence(r) == 13
    with pytest.raises(ValueError):
        E.episodes_to_convergence_eval(ep[:-1], r)


def test_vft_velocity_reference():
    # a UAV flying exactly on its VFT with the VFT's velocity has e_v = 0 against the slot but not against
    # the leader when the eq. (10)-(11) bearing turns (leader passing the origin at 150-300 m)
    path = P.smooth_path([-300.0, 200.0, 50.0], 60.0, 16.0, 0.0, 0.0, 0.0, 0.0, (0.0,), (0.1,), (0.0,), 0.0, 0.1, 0.0)
    env = AwpfEnv("awpf", "paper", 20.0, velocity_reference="vft")
    env.reset(seed=0, options={"path": path, "beta_rad": 0.5})
    t = 10.0
    env.t_s = t
    v = env.vft_velocity(t)
    np.testing.assert_allclose(v, (env._vft(t + 1e-3) - env._vft(t - 1e-3)) / 2e-3, atol=1e-2)
    env.dyn.reset(env._vft(t), v)
    e_d, e_v = env.errors()
    assert e_d == pytest.approx(0.0, abs=1e-9) and e_v == pytest.approx(0.0, abs=1e-9)
    lead = AwpfEnv("awpf", "paper", 20.0)
    lead.reset(seed=0, options={"path": path, "beta_rad": 0.5})
    lead.t_s = t
    lead.dyn.reset(env._vft(t), v)
    # slot speed relative to the leader: r_f * bearing rate = 20 m * 16 m/s * cos(...) / r  ~ 0.6-0.9 m/s here
    assert lead.errors()[1] > 0.3
    with pytest.raises(ValueError, match="velocity_reference"):
        AwpfEnv("awpf", "paper", 20.0, velocity_reference="nope")
