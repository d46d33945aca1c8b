"""Held-out evaluation of path followers in the disturbed ``fixedwing`` environment (issue 15 item 3).

Every follower flies the SAME held-out episodes: :class:`~companion.awpf.disturbed_env.DisturbedAwpfEnv`
reset with seed ``s`` in :data:`HELD_OUT_SEEDS` fixes the leader path, the start and the disturbance
(wind, gust and GPS-noise sequences, lag, delay), independently of the follower's actions. The
episodes start in the following phase (the training envs' "near" start: within +-15 m of the VFT,
flying with the leader; slot bearing beta drawn from the seed), since the question is how well a
follower holds its slot in the disturbances (from far starts the 60 s episode mostly measures whether a
fixed wing turned round in time: 2 of 20 far starts are not caught by the base law alone). The
environment is built with the 2 s look-ahead for everyone (same path length, same random draws); a
follower with another observation look-ahead (the paper-literal observation, 0 s) gets its
observation rebuilt with its own after the reset.

Per episode (``e_d`` on the TRUE state, eq. 13, every 0.1 s control cycle):

* ``following_error_m``: mean ``e_d`` over the following phase (from the first ``e_d < 3 m``,
  Section VI-A; NaN if never: :func:`companion.awpf.evaluate.following_phase_error`);
* ``tail_error_m``: mean ``e_d`` over the last :data:`TAIL_S` s (always defined; the statistics use it).

Statistics (pure): :func:`t_interval` (mean, 95 % Student-t half-width), :func:`paired_test`
(paired differences over the same held-out episodes: mean, 95 % CI, paired t-test and Wilcoxon
signed-rank p-values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from companion.awpf.disturbed_env import DisturbedAwpfEnv
from companion.awpf.evaluate import following_phase_error
from companion.guidance.pd_follower import PD_GAINS_FIXEDWING, pd_velocity

#: Seeds of the held-out episodes (never a training reset seed: training seeds are 0-4 and only
#: seed the first reset).
HELD_OUT_SEEDS: tuple[int, ...] = tuple(range(900_000, 900_008))
EPISODE_S: float = 60.0
#: Tail window of ``tail_error_m``, s.
TAIL_S: float = 40.0
#: Look-ahead of the evaluation environment (the mission's VFTS AHEAD for fixedwing), s.
ENV_LOOKAHEAD_S: float = 2.0


def actor_controller(actor_fn, obs_lookahead_s: float = ENV_LOOKAHEAD_S):
    """Controller of a trained actor: ``actor_fn(obs [13]) -> v [3]``; the observation with ``obs_lookahead_s``."""
    def c(env, obs):
        return actor_fn(obs)
    c.obs_lookahead_s = float(obs_lookahead_s)
    return c


def analytic_controller(horizon_s: float = ENV_LOOKAHEAD_S):
    """The analytic law ``(u_ie(t + L) - u)/L`` on the navigation estimate (the mission's deadbeat: L = 2 s)."""
    def c(env, obs):
        pos = env.follower_inputs()[0]
        return (env._vft(env.t_s + horizon_s) - pos[0]) / horizon_s
    c.obs_lookahead_s = ENV_LOOKAHEAD_S
    return c


def pd_controller(gains=PD_GAINS_FIXEDWING):
    """The tuned PD follower (:mod:`companion.guidance.pd_follower`) on the navigation estimate."""
    def c(env, obs):
        pos, vel, now, ahead, lv = env.follower_inputs()
        return pd_velocity(pos, vel, now, ahead, gains)[0]
    c.obs_lookahead_s = ENV_LOOKAHEAD_S
    return c


def rollout(env: DisturbedAwpfEnv, controller, seed: int) -> dict:
    """One held-out episode; ``{"following_error_m", "tail_error_m", "e_d_m" [T]}``."""
    env.lookahead_s = ENV_LOOKAHEAD_S
    beta = float(np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi))
    obs, _ = env.reset(seed=seed, options={"near_start": True, "beta_rad": beta})
    env.lookahead_s = controller.obs_lookahead_s
    try:
        obs = env._obs()
        e = []
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(np.asarray(controller(env, obs), dtype=np.float64))
            e.append(info["e_d_m"])
            done = term or trunc
    finally:
        env.lookahead_s = ENV_LOOKAHEAD_S
    e = np.asarray(e)
    n_tail = int(round(TAIL_S / env.dt_s))
    return {"following_error_m": following_phase_error(e), "tail_error_m": float(np.mean(e[-n_tail:])),
            "steps": int(e.size), "e_d_m": e}


def evaluate(controller, seeds=HELD_OUT_SEEDS, variant: str = "awpf") -> dict:
    """``{"following_error_m": [N], "tail_error_m": [N]}`` over the held-out ``seeds`` (lists, NaN allowed)."""
    env = DisturbedAwpfEnv(variant, episode_s=EPISODE_S, lookahead_s=ENV_LOOKAHEAD_S)
    rows = [rollout(env, controller, s) for s in seeds]
    return {"seeds": list(seeds), "following_error_m": [r["following_error_m"] for r in rows],
            "tail_error_m": [r["tail_error_m"] for r in rows],
            "truncated": [r["steps"] < int(round(EPISODE_S / env.dt_s)) for r in rows]}


@dataclass(frozen=True)
class Interval:
    mean: float
    half_width: float   #: 95 % Student-t half-width (NaN for n < 2)
    n: int


def t_interval(x, level: float = 0.95) -> Interval:
    """Mean and Student-t ``level`` half-width of the finite values of ``x``."""
    v = np.asarray(x, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Interval(float("nan"), float("nan"), 0)
    if v.size < 2:
        return Interval(float(v[0]), float("nan"), 1)
    hw = stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
    return Interval(float(v.mean()), float(hw), int(v.size))


@dataclass(frozen=True)
class PairedResult:
    diff: Interval        #: mean of a - b over the pairs with both finite, 95 % CI
    p_t: float            #: paired t-test p-value (two-sided)
    p_wilcoxon: float     #: Wilcoxon signed-rank p-value (two-sided)
    a_better: int         #: pairs with a < b
    n: int


def paired_test(a, b) -> PairedResult:
    """Paired comparison of ``a`` and ``b`` ``[N]`` (same held-out episodes; lower is better)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired_test: shapes differ, {a.shape} vs {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    if d.size < 2:
        return PairedResult(t_interval(d), float("nan"), float("nan"), int(np.sum(d < 0)), int(d.size))
    p_t = float(stats.ttest_rel(a[ok], b[ok]).pvalue)
    p_w = float(stats.wilcoxon(d).pvalue) if np.any(d != 0) else 1.0
    return PairedResult(t_interval(d), p_t, p_w, int(np.sum(d < 0)), int(d.size))
