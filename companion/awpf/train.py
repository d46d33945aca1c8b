"""DDPG trainer for AWPF and its reference algorithms (paper Algorithm 1), one file, top to bottom.

Usage (``scripts/train_awpf.py`` is a thin wrapper)::

    from companion.awpf.train import DdpgConfig, train
    result = train(DdpgConfig(variant="awpf", dynamics="paper", seed=0, episodes=200, out_dir="out/awpf/x"))

Writes into ``out_dir``: ``log.csv`` (one row per episode), ``eval.csv`` (greedy evaluation
every ``eval_every`` episodes), ``ckpt_XXXX.pt`` (actor + critic) every ``checkpoint_every``
episodes, ``actor.pt`` (the final actor, the format :mod:`companion.awpf.policy` loads) and
``actor_best.pt`` (the actor of the greedy evaluation with the highest return: a validation
episode on its own seeded random path, never the mission path).

Determinism: one seed (``cfg.seed``) drives torch's initialisation, the numpy generator
of exploration noise and replay sampling, and the environment's first reset; torch runs
with ``use_deterministic_algorithms(True)`` and one thread, so the same seed gives the same
run on the same CPU/library build.
"""

from __future__ import annotations

import csv
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from companion.awpf.disturbed_env import DisturbedAwpfEnv
from companion.awpf.env import make_env
from companion.awpf.evaluate import following_phase_error
from companion.awpf.networks import Actor, Critic


@dataclass
class DdpgConfig:
    """DDPG hyperparameters. Table 1 gives the first six; the rest are Skyweave's documented choices.

    Documented additions of the second session (all off by default, so the defaults are the first
    session's DDPG; the shipped policies and the benchmark set them, see docs/awpf.md and
    ``scripts/train_awpf.py``):

    * ``headings`` ``any``: training leader paths with every mean track (the first session's paths
      only headed radially outward +-60 deg, and the mission runner had to rotate the policy into
      that frame); default ``any``.
    * ``residual_mps``/``residual_base``/``final_init``: the actor outputs the commanded velocity as a
      bounded residual around a base command (``networks.Actor``): ``reach`` = ``(u_ie(t+L) - u)/L``,
      the velocity that reaches the observed VFT slot in the look-ahead ``L`` (on station: the VFT's
      velocity, i.e. the leader velocity the observation implies); ``velocity`` = the own velocity.
      The base law alone is reported next to every trained figure (it follows to 0.00 m in ``paper``
      and 0.03 m in ``fixedwing``), so what DDPG adds or costs is visible.
    * ``actor_delay_steps``: critic burn-in (no actor update for this many steps after the warm-up);
      measured: without it the untrained critic's gradients pushed a residual actor to +-3 m/s within
      ~10 episodes (paper: 0 -> 3 m following error).
    * ``actor_every`` (TD3's policy delay), ``target_noise_mps`` (TD3's target policy smoothing; one
      critic, so still DDPG), ``updates_per_step``, ``n_step`` (n-step targets), ``critic_miss``
      (critic input: the predicted miss of the VFT slot): implemented and tried; not used by the
      shipped policies unless their manifest/README says so.
    * ``velocity_reference`` ``vft``: the reward's e_v against the VFT slot's velocity instead of the
      leader's (eq. 14 as printed); an option, tried for ``fixedwing``, not used by the shipped policies.
    * ``shared_actor`` (default for ``fwpf-d-f``): one per-UAV actor shared over the formation, and
      ``formation_guard`` ``max``: the 300 m divergence cut per UAV.
    * ``disturbance`` (issue 15, session 9): a preset name of :data:`companion.awpf.disturbance.PRESETS`
      (``fixedwing_wind``) or a dict of :class:`~companion.awpf.disturbance.DisturbanceSpec` fields:
      train (and run the greedy evaluation) in :class:`~companion.awpf.disturbed_env.DisturbedAwpfEnv`
      (``fixedwing`` only; wind, turbulence, navigation errors, autopilot lag drawn per episode). None
      (default): the calm environments, bit-identical to before.
    * evaluation every ``eval_every`` episodes (default 1): the noise-free return on which
      convergence is judged (``evaluate.episodes_to_convergence_eval``).
    """

    # --- what to train ---
    variant: str = "awpf"            #: awpf | fwpf-d | fwpf-dv | fwpf-d-f
    dynamics: str = "paper"          #: paper | fixedwing
    seed: int = 0
    episodes: int = 200
    episode_s: float | None = None   #: None -> env default (paper 100 s, fixedwing 60 s)
    lookahead_s: float | None = None #: VFT look-ahead of the observation; None -> env default
    velocity_lag_s: float | None = None  #: ``paper`` dynamics velocity lag; None -> env default
    headings: str = "any"            #: training leader headings: any (default) | outward (first session)
    formation_guard: str = "max"     #: fwpf-d-f divergence guard: max (any UAV > 300 m) | mean
    velocity_reference: str = "leader"   #: reward e_v against: leader (eq. 14 as printed) | vft (own slot)
    disturbance: str | dict | None = None  #: None: calm; preset name / DisturbanceSpec fields (see above)
    # --- Table 1 ---
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    batch_size: int = 128
    tau: float = 0.01                #: soft replacement
    buffer_size: int = 50_000        #: memory capacity
    # --- not in the paper ---
    hidden: tuple[int, ...] = (128, 128)   #: ReLU hidden layers of actor and critic (see docs/awpf.md: CPU budget)
    noise_std: float = 0.1           #: Gaussian exploration noise (first episode), fraction of the action half-range
    noise_halflife_steps: float = 2000.0  #: noise_std halves every this many environment steps ...
    noise_min: float = 0.005         #: ... down to this floor (0.39 m/s for paper): see docs/awpf.md on why
    warmup_steps: int = 256          #: transitions stored before the first update
    warmup_random: bool = False      #: True: uniform-random actions during the warm-up (else mu(s) + noise)
    update_every: int = 1            #: environment steps per gradient update
    reward_scale: float = 0.01       #: rewards are multiplied by this inside the critic (keeps Q ~ O(1))
    # --- documented additions of the second session (defaults = off = the first session's DDPG) ---
    residual_mps: float = 0.0        #: > 0: actor outputs base + residual_mps * tanh(.) (networks.Actor)
    residual_base: str = "velocity"  #: velocity (own velocity) | reach ((u_ie(t+L) - u)/L, L = the look-ahead)
    n_step: int = 1                  #: n-step TD targets (1: the paper's eq. 22); documented addition
    critic_miss: bool = False        #: critic also gets the predicted miss of the VFT slot (networks.Critic)
    actor_delay_steps: int = 0       #: critic burn-in: no actor update before warmup + this many env steps
    actor_every: int = 1             #: actor (and target) update every N critic updates (TD3's policy delay)
    shared_actor: bool | None = None #: per-UAV actor shared over a formation; None -> True for fwpf-d-f only
    final_init: float | None = None  #: actor output layer init +-final_init (DDPG paper: 3e-3); None: torch default
    updates_per_step: int = 1        #: gradient updates per update step (with update_every: updates per env step)
    target_noise_mps: float = 0.0    #: TD3-style target policy smoothing: N(0, sd) on the target action, m/s ...
    target_noise_clip_mps: float = 0.0   #: ... clipped to +-this (0: 2 x sd); single critic, still DDPG
    eval_every: int = 1              #: greedy evaluation episode every N episodes (0: never); convergence uses it
    eval_seed: int = 12345           #: seed of the evaluation episode
    checkpoint_every: int = 50
    out_dir: str = "out/awpf/run"
    progress: bool = True


#: The recipes of the shipped policies and of the benchmark (``scripts/train_awpf.py --recipe residual``,
#: the script's default): DdpgConfig overrides per dynamics (all variants of a dynamics get the same).
RECIPES: dict[str, dict[str, dict]] = {
    "residual": {
        "paper": {"residual_mps": 3.0, "final_init": 0.003, "residual_base": "reach", "actor_delay_steps": 5000},
        "fixedwing": {"residual_mps": 0.25, "final_init": 0.003, "residual_base": "reach", "actor_delay_steps": 6000,
                      "episode_s": 20.0, "update_every": 2, "eval_every": 5, "noise_halflife_steps": 10000.0},
    },
    "plain": {"paper": {}, "fixedwing": {"update_every": 2, "noise_halflife_steps": 10000.0}},
    # issue 15 (session 9): the disturbed fixedwing training (docs/bench/awpf_disturbed.md); the residual bound
    # is 1 m/s, not 0.25: a 0.25 m/s residual cannot answer a 1-2 m/s gust, so learning could not matter
    "disturbed": {"fixedwing": {"residual_mps": 1.0, "final_init": 0.003, "residual_base": "reach",
                                "actor_delay_steps": 3000, "episode_s": 20.0, "update_every": 2, "eval_every": 5,
                                "noise_halflife_steps": 10000.0, "disturbance": "fixedwing_wind"}},
    "disturbed-plain": {"fixedwing": {"episode_s": 20.0, "update_every": 2, "eval_every": 5,
                                      "noise_halflife_steps": 10000.0, "disturbance": "fixedwing_wind"}},
}


@dataclass
class TrainResult:
    actor: Actor
    log: list[dict] = field(default_factory=list)
    evals: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    out_dir: Path | None = None


def _soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    tp = list(target.parameters())
    sp = list(source.parameters())
    with torch.no_grad():
        torch._foreach_mul_(tp, 1.0 - tau)
        torch._foreach_add_(tp, sp, alpha=tau)


def greedy_episode(actor: Actor, env, seed: int) -> dict:
    """Run one noise-free episode; return its return, error series and speed series."""
    obs, info = env.reset(seed=seed)
    e_d, speed, ret = [], [], 0.0
    done = False
    while not done:
        with torch.no_grad():
            a = actor(torch.as_tensor(obs).unsqueeze(0)).squeeze(0).numpy()
        obs, r, term, trunc, info = env.step(a)
        ret += r
        e_d.append(np.mean(info["e_d_m"]))
        speed.append(np.mean(info["speed_mps"]))
        done = term or trunc
    return {"return": ret, "e_d_m": np.array(e_d), "speed_mps": np.array(speed)}


def save_actor(actor: Actor, path: Path, meta: dict) -> None:
    """Save the actor in the shipped format: ``{"format", "state_dict", "meta"}`` (loadable with weights_only)."""
    torch.save({"format": "skyweave-awpf-actor-v1", "state_dict": actor.state_dict(),
                "meta": dict(meta, obs_dim=actor.obs_dim, act_dim=actor.act_dim, hidden=list(actor.hidden),
                             residual_mps=actor.residual_mps, shared=actor.shared, base=actor.base,
                             base_horizon_s=actor.base_horizon_s)},
               path)


def train(cfg: DdpgConfig, env=None, eval_env=None) -> TrainResult:
    """Train DDPG per ``cfg`` (``env``/``eval_env`` override the variant's environments, e.g. in tests)."""
    # ---- 1. seeding and determinism ----
    torch.manual_seed(cfg.seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    # ---- 2. environment, networks, targets, optimisers ----
    if cfg.disturbance is not None:
        if cfg.dynamics != "fixedwing" or cfg.variant == "fwpf-d-f":
            raise ValueError("disturbance: only the single-UAV fixedwing variants (awpf, fwpf-d, fwpf-dv)")
        dkw = dict(episode_s=cfg.episode_s, lookahead_s=cfg.lookahead_s, headings=cfg.headings,
                   velocity_reference=cfg.velocity_reference)
        env = env if env is not None else DisturbedAwpfEnv(cfg.variant, cfg.disturbance, **dkw)
        eval_env = eval_env if eval_env is not None else DisturbedAwpfEnv(cfg.variant, cfg.disturbance, **dkw)
    env = env if env is not None else make_env(cfg.variant, cfg.dynamics, cfg.episode_s, cfg.lookahead_s,
                                                    cfg.velocity_lag_s, cfg.headings, cfg.formation_guard,
                                                    cfg.velocity_reference)
    eval_env = eval_env if eval_env is not None else make_env(cfg.variant, cfg.dynamics, cfg.episode_s,
                                                              cfg.lookahead_s, cfg.velocity_lag_s, cfg.headings,
                                                              cfg.formation_guard, cfg.velocity_reference)
    obs_dim = env.observation_space.shape[0]
    act_dim = env.action_space.shape[0]
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    half = (high - low) / 2
    shared = (cfg.variant == "fwpf-d-f") if cfg.shared_actor is None else bool(cfg.shared_actor)
    horizon = float(getattr(env, "lookahead_s", 0.0)) or float(getattr(env, "dt_s", 1.0))
    akw = dict(residual_mps=cfg.residual_mps, shared=shared, base=cfg.residual_base, base_horizon_s=horizon)
    ckw = dict(residual_mps=cfg.residual_mps, base=cfg.residual_base, base_horizon_s=horizon,
               miss_feature=cfg.critic_miss)
    actor = Actor(obs_dim, act_dim, low, high, cfg.hidden, final_init=cfg.final_init, **akw)
    critic = Critic(obs_dim, act_dim, low, high, cfg.hidden, **ckw)
    actor_t = Actor(obs_dim, act_dim, low, high, cfg.hidden, **akw)
    critic_t = Critic(obs_dim, act_dim, low, high, cfg.hidden, **ckw)
    t_noise_clip = cfg.target_noise_clip_mps if cfg.target_noise_clip_mps > 0 else 2.0 * cfg.target_noise_mps
    t_low, t_high = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
    actor_t.load_state_dict(actor.state_dict())
    critic_t.load_state_dict(critic.state_dict())
    opt_a = torch.optim.Adam(actor.parameters(), lr=cfg.actor_lr)
    opt_c = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr)

    # ---- 3. replay buffer (preallocated ring) ----
    buf_o = np.zeros((cfg.buffer_size, obs_dim), np.float32)
    buf_a = np.zeros((cfg.buffer_size, act_dim), np.float32)
    buf_r = np.zeros((cfg.buffer_size, 1), np.float32)
    buf_o2 = np.zeros((cfg.buffer_size, obs_dim), np.float32)
    buf_d = np.zeros((cfg.buffer_size, 1), np.float32)   # 1 = terminal (never bootstrapped); truncation bootstraps
    buf_g = np.zeros((cfg.buffer_size, 1), np.float32)   # discount of the bootstrap: gamma ** (steps summed)
    n_stored, ptr = 0, 0
    if cfg.n_step < 1:
        raise ValueError(f"n_step must be >= 1, got {cfg.n_step}")
    pending: list[tuple[np.ndarray, np.ndarray, float]] = []   # (obs, act, scaled reward) awaiting n steps

    def store(o2: np.ndarray, term: bool, flush: bool) -> None:
        """Move the oldest pending transition(s) into the ring with their n-step reward (eq. 22 for n = 1)."""
        nonlocal ptr, n_stored
        while pending and (flush or len(pending) >= cfg.n_step):
            m = len(pending)
            ret = sum(cfg.gamma ** k * pending[k][2] for k in range(m))
            buf_o[ptr], buf_a[ptr], buf_r[ptr, 0] = pending[0][0], pending[0][1], ret
            buf_o2[ptr], buf_d[ptr, 0], buf_g[ptr, 0] = o2, float(term), cfg.gamma ** m
            ptr = (ptr + 1) % cfg.buffer_size
            n_stored = min(n_stored + 1, cfg.buffer_size)
            pending.pop(0)
            if not flush:
                break

    log_f = open(out / "log.csv", "w", newline="")
    log_w = csv.DictWriter(log_f, ["episode", "return", "mean_e_d_m", "following_error_m", "steps",
                                   "total_steps", "critic_loss", "actor_loss", "wall_s"])
    log_w.writeheader()
    eval_f = open(out / "eval.csv", "w", newline="")
    eval_w = csv.DictWriter(eval_f, ["episode", "return", "following_error_m", "final_e_d_m", "wall_s"])
    eval_w.writeheader()
    result = TrainResult(actor=actor, out_dir=out)
    meta = {k: v for k, v in asdict(cfg).items()
            if k in ("variant", "dynamics", "seed", "episodes", "episode_s", "headings", "residual_mps",
                     "velocity_reference")}
    if cfg.disturbance is not None:
        meta["disturbance"] = cfg.disturbance
    meta["shared"] = shared
    meta["lookahead_s"] = float(getattr(env, "lookahead_s", 0.0))
    meta["velocity_lag_s"] = float(getattr(getattr(env, "dyn", None), "tau_s", 0.0))

    # ---- 4. the loop of Algorithm 1 ----
    t0 = time.perf_counter()
    total_steps = 0
    n_critic_updates = 0
    best_eval_return = -np.inf
    bar = tqdm(range(1, cfg.episodes + 1), desc=f"{cfg.variant}/{cfg.dynamics}/s{cfg.seed}",
               disable=not cfg.progress, mininterval=2.0)
    for ep in bar:
        obs, info = env.reset(seed=cfg.seed if ep == 1 else None)
        noise = max(cfg.noise_min, cfg.noise_std * 0.5 ** (total_steps / cfg.noise_halflife_steps))
        ep_ret, e_ds, c_losses, a_losses = 0.0, [], [], []
        done = False
        while not done:
            # 4a. action = mu(s) + N (optionally uniform random during the warm-up), clipped to the bounds
            if cfg.warmup_random and total_steps < cfg.warmup_steps:
                act = rng.uniform(low, high)
            else:
                with torch.no_grad():
                    act = actor(torch.as_tensor(obs).unsqueeze(0)).squeeze(0).numpy().astype(np.float64)
                act = np.clip(act + rng.normal(0.0, noise, act_dim) * half, low, high)
            obs2, r, term, trunc, info = env.step(act)
            done = term or trunc
            # 4b. store the transition (n-step: once n rewards are known, and all at the episode's end)
            pending.append((obs, act, r * cfg.reward_scale))
            store(obs2, bool(term), flush=done)
            obs = obs2
            ep_ret += r
            e_ds.append(float(np.mean(info["e_d_m"])))
            total_steps += 1
            # 4c. DDPG updates from random minibatches (eq. 20-22)
            do_update = total_steps >= cfg.warmup_steps and total_steps % cfg.update_every == 0 \
                and n_stored >= cfg.batch_size
            for _ in range(cfg.updates_per_step if do_update else 0):
                idx = rng.integers(0, n_stored, cfg.batch_size)
                o, a, rr, o2, d, g = (torch.as_tensor(x[idx]) for x in (buf_o, buf_a, buf_r, buf_o2, buf_d, buf_g))
                with torch.no_grad():
                    a2 = actor_t(o2)
                    if cfg.target_noise_mps > 0:   # target policy smoothing (documented addition)
                        eps = torch.as_tensor(rng.normal(0.0, cfg.target_noise_mps, a2.shape), dtype=torch.float32)
                        a2 = torch.clamp(a2 + eps.clamp(-t_noise_clip, t_noise_clip), t_low, t_high)
                    y = rr + g * (1.0 - d) * critic_t(o2, a2)                # eq. (22) (g = gamma for n = 1)
                c_loss = torch.mean((y - critic(o, a)) ** 2)                              # eq. (21)
                opt_c.zero_grad()
                c_loss.backward()
                opt_c.step()
                _soft_update(critic_t, critic, cfg.tau)                                   # soft replacement
                c_losses.append(c_loss.item())
                n_critic_updates += 1
                if total_steps < cfg.warmup_steps + cfg.actor_delay_steps or n_critic_updates % cfg.actor_every:
                    continue   # critic burn-in / policy delay (documented additions; off by default)
                a_loss = -critic(o, actor(o)).mean()                                      # eq. (20)
                opt_a.zero_grad()
                a_loss.backward()
                opt_a.step()
                _soft_update(actor_t, actor, cfg.tau)
                a_losses.append(a_loss.item())
        # ---- 5. per-episode log, greedy evaluation, checkpoints ----
        row = {"episode": ep, "return": ep_ret, "mean_e_d_m": float(np.mean(e_ds)),
               "following_error_m": following_phase_error(np.array(e_ds)), "steps": len(e_ds),
               "total_steps": total_steps, "critic_loss": float(np.mean(c_losses)) if c_losses else float("nan"),
               "actor_loss": float(np.mean(a_losses)) if a_losses else float("nan"),
               "wall_s": time.perf_counter() - t0}
        log_w.writerow(row)
        log_f.flush()
        result.log.append(row)
        if cfg.eval_every and (ep % cfg.eval_every == 0 or ep == cfg.episodes):
            g = greedy_episode(actor, eval_env, cfg.eval_seed)
            erow = {"episode": ep, "return": g["return"], "following_error_m": following_phase_error(g["e_d_m"]),
                    "final_e_d_m": float(g["e_d_m"][-1]), "wall_s": time.perf_counter() - t0}
            eval_w.writerow(erow)
            eval_f.flush()
            result.evals.append(erow)
            if g["return"] > best_eval_return:   # keep the best validation actor (actor_best.pt)
                best_eval_return = g["return"]
                save_actor(actor, out / "actor_best.pt", dict(meta, best_episode=ep, best_eval_return=g["return"]))
            bar.set_postfix(ret=f"{ep_ret:.0f}", eval_err=f"{erow['following_error_m']:.2f}")
        if cfg.checkpoint_every and ep % cfg.checkpoint_every == 0:
            torch.save({"actor": actor.state_dict(), "critic": critic.state_dict(), "episode": ep},
                       out / f"ckpt_{ep:04d}.pt")
    log_f.close()
    eval_f.close()
    result.wall_s = time.perf_counter() - t0
    save_actor(actor, out / "actor.pt", dict(meta, wall_s=result.wall_s, total_steps=total_steps))
    return result
