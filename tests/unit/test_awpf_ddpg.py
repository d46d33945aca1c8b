"""DDPG trainer: solves a small tracking task with a known optimum; same seed -> identical updates."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from companion.awpf.networks import Actor
from companion.awpf.observation import OBS_DIM, OBS_POS, OBS_VFT, POS_SCALE_M, observation
from companion.awpf.train import DdpgConfig, train


class StaticTargetEnv(gym.Env):
    """Reach a static target within +-8 m per axis from rest at the origin; v_cmd in [-10, 10]^3 m/s, dt 1 s.

    Reward ``-e_d`` after each step. Known optimum: ``v = target - position`` on the first step
    (reachable since every axis offset is <= 8 < 10 m/s * 1 s), then 0: return 0, e_d = 0.
    """

    def __init__(self, steps: int = 4):
        self.steps = steps
        self.action_space = spaces.Box(-10.0, 10.0, (3,), np.float32)
        self.observation_space = spaces.Box(-100.0, 100.0, (OBS_DIM,), np.float32)

    def _obs(self):
        return observation(self.pos, self.vel, self.target, np.zeros(3))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.target = self.np_random.uniform(-8.0, 8.0, 3)
        self.pos, self.vel, self.k = np.zeros(3), np.zeros(3), 0
        return self._obs(), {"e_d_m": float(np.linalg.norm(self.target)), "speed_mps": 0.0}

    def step(self, action):
        self.vel = np.clip(np.asarray(action, dtype=np.float64), -10.0, 10.0)
        self.pos = self.pos + self.vel
        self.k += 1
        e = float(np.linalg.norm(self.target - self.pos))
        return self._obs(), -e, False, self.k >= self.steps, {"e_d_m": e, "speed_mps": float(np.linalg.norm(self.vel))}


def _first_step_error(actor: Actor, n: int = 50) -> float:
    env = StaticTargetEnv()
    errs = []
    for s in range(n):
        obs, _ = env.reset(seed=10_000 + s)
        with torch.no_grad():
            a = actor(torch.as_tensor(obs)[None])[0].numpy()
        _, _, _, _, info = env.step(a)
        errs.append(info["e_d_m"])
    return float(np.mean(errs))


def _cfg(tmp_path, **kw):
    base = dict(variant="awpf", seed=0, episodes=450, hidden=(64, 64), warmup_steps=200, warmup_random=True,
                eval_every=0,
                checkpoint_every=0, reward_scale=0.1, out_dir=str(tmp_path), progress=False)
    base.update(kw)
    return DdpgConfig(**base)


@pytest.mark.slow
def test_ddpg_solves_static_target_task(tmp_path):
    # zero action leaves the mean target distance (~8 m); the optimum is 0 m
    res = train(_cfg(tmp_path), env=StaticTargetEnv(), eval_env=StaticTargetEnv())
    err = _first_step_error(res.actor)
    assert err < 1.5, f"DDPG first-step error {err:.2f} m (zero action ~8 m, optimum 0 m)"
    assert (tmp_path / "log.csv").is_file() and (tmp_path / "actor.pt").is_file()


def _params(actor):
    return torch.cat([p.detach().flatten() for p in actor.parameters()])


def test_same_seed_identical_first_updates(tmp_path):
    kw = dict(episodes=15, warmup_steps=20, batch_size=16)
    a = train(_cfg(tmp_path / "a", **kw), env=StaticTargetEnv(), eval_env=StaticTargetEnv())
    b = train(_cfg(tmp_path / "b", **kw), env=StaticTargetEnv(), eval_env=StaticTargetEnv())
    c = train(_cfg(tmp_path / "c", seed=1, **kw), env=StaticTargetEnv(), eval_env=StaticTargetEnv())
    assert a.log[-1]["total_steps"] == 60      # 40 updates ran after the warm-up
    assert torch.equal(_params(a.actor), _params(b.actor))
    np.testing.assert_array_equal([r["critic_loss"] for r in a.log], [r["critic_loss"] for r in b.log])
    assert np.isfinite(a.log[-1]["critic_loss"])
    assert not torch.equal(_params(a.actor), _params(c.actor))


def test_actor_respects_bounds():
    act = Actor(OBS_DIM, 3, [-78.0] * 3, [78.0] * 3, (16, 16))
    with torch.no_grad():
        out = act(torch.randn(100, OBS_DIM) * 50)
    assert torch.all(out.abs() <= 78.0 + 1e-4)
