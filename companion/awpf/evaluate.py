"""Evaluation of path-following policies (Section VI-A, Fig. 7-9).

Definitions (used by the trainer, ``scripts/eval_awpf.py`` and the manifest):

* following phase: from the first step whose following error ``e_d`` (eq. 13) is below
  ``FOLLOWING_THRESHOLD_M`` = 3 m (Section VI-A) to the end of the episode;
* following error: the mean of ``e_d`` over the following phase (NaN if it never starts);
* episodes to convergence (the issue's definition): the first episode ``k`` after which the
  10-episode moving average of the episode return stays within 5 % of its final value (the
  moving average of the last 10 episodes). On the TRAINING return this is dominated by the
  random paths, starts and exploration noise of each episode (+-10 % between episodes), so the
  benchmark reports it on the deterministic EVALUATION return as well
  (:func:`episodes_to_convergence_eval`): a noise-free greedy episode on one fixed seeded path
  and start, run every ``eval_every`` episodes during training (``eval.csv``); same 10-point
  moving average and 5 % band, reported as the training episode at which it is reached.
"""

from __future__ import annotations

import numpy as np

from companion.awpf import paths as P
from companion.awpf import policy as pol
from companion.awpf.numpy_actor import export_actor
from companion.awpf.rewards import FOLLOWING_THRESHOLD_M


def following_phase_start(e_d_m: np.ndarray, threshold_m: float = FOLLOWING_THRESHOLD_M) -> int | None:
    """Index of the first step with ``e_d < threshold_m`` (``None`` if never)."""
    e = np.asarray(e_d_m, dtype=np.float64)
    hit = np.flatnonzero(e < threshold_m)
    return int(hit[0]) if hit.size else None


def following_phase_error(e_d_m: np.ndarray, threshold_m: float = FOLLOWING_THRESHOLD_M) -> float:
    """Mean ``e_d`` (m) over the following phase (see module doc); NaN if it never starts.

    ``e_d_m`` is ``[T]`` (one UAV) or ``[T, P]`` (a formation: the phase starts when every UAV's
    error is below the threshold, and the mean runs over all UAVs and steps).
    """
    e = np.asarray(e_d_m, dtype=np.float64)
    worst = e if e.ndim == 1 else e.max(axis=1)
    k = following_phase_start(worst, threshold_m)
    return float("nan") if k is None else float(np.mean(e[k:]))


def moving_average(x: np.ndarray, window: int = 10) -> np.ndarray:
    """Trailing moving average ``[len(x) - window + 1]`` (entry j averages x[j : j+window])."""
    x = np.asarray(x, dtype=np.float64)
    if x.size < window:
        raise ValueError(f"moving_average: need >= {window} values, got {x.size}")
    c = np.cumsum(np.concatenate([[0.0], x]))
    return (c[window:] - c[:-window]) / window


def episodes_to_convergence(returns: np.ndarray, window: int = 10, tol: float = 0.05) -> int:
    """First episode (1-based, the last episode of its window) after which the moving average stays within ``tol`` of its final value."""
    ma = moving_average(returns, window)
    final = ma[-1]
    ok = np.abs(ma - final) <= tol * abs(final)
    bad = np.flatnonzero(~ok)
    j = 0 if bad.size == 0 else int(bad[-1]) + 1
    return j + window  # episode number (1-based) of the last episode in window j


def episodes_to_convergence_eval(episodes, returns, window: int = 10, tol: float = 0.05) -> int:
    """:func:`episodes_to_convergence` on the greedy evaluation returns ``returns [N]`` taken after training
    episodes ``episodes [N]``: the training episode after which the ``window``-point moving average of the
    evaluation return stays within ``tol`` of its final value."""
    ep = np.asarray(episodes, dtype=np.int64)
    r = np.asarray(returns, dtype=np.float64)
    if ep.shape != r.shape or ep.ndim != 1:
        raise ValueError(f"episodes_to_convergence_eval: need two equal 1-D arrays, got {ep.shape} and {r.shape}")
    j = episodes_to_convergence(r, window, tol)   # 1-based index of the last evaluation of the first good window
    return int(ep[j - 1])


#: Leader speed of the ``fixedwing`` mission evaluation, m/s (inside the 19.7-34.7 m/s band with
#: room for the outer formation slots in turns; the training leaders fly 22.7-28.7 m/s).
FIXEDWING_MISSION_SPEED_MPS: float = 25.0

# ---------------------------------------------------------------------------
# rollouts (policy_fn: [B, 13] normalised observations -> [B, 3] commanded velocities, m/s)
# ---------------------------------------------------------------------------

def rollout_single(policy_fn, dynamics: str, seed: int, episode_s: float | None = None,
                   variant: str = "awpf", lookahead_s: float | None = None) -> dict:
    """One episode of :class:`AwpfEnv` on the seeded random path: ``e_d_m [T]``, ``speed_mps [T]``, return."""
    from companion.awpf.env import AwpfEnv

    env = AwpfEnv(variant, dynamics, episode_s, lookahead_s=lookahead_s, max_error_m=np.inf)
    obs, _ = env.reset(seed=seed)
    e_d, speed, ret, done = [], [], 0.0, False
    while not done:
        obs, r, term, trunc, info = env.step(policy_fn(obs[None])[0])
        e_d.append(info["e_d_m"])
        speed.append(info["speed_mps"])
        ret += r
        done = term or trunc
    return {"e_d_m": np.array(e_d), "speed_mps": np.array(speed), "return": ret}


#: Seeds of the all-heading check (random leader paths with every mean track, random formation slot, the
#: training start distribution's far start); disjoint from the trainer's default evaluation seed 12345.
ALL_HEADING_SEEDS = tuple(range(1000, 1020))


def all_heading_error(policy_fn, dynamics: str, lookahead_s: float | None = None, seeds=ALL_HEADING_SEEDS,
                      episode_s: float | None = None) -> dict:
    """Mean following error (and mean e_d) of single-UAV episodes on seeded all-heading paths (far starts)."""
    fe, md = [], []
    for s in seeds:
        r = rollout_single(policy_fn, dynamics, int(s), episode_s, "awpf", lookahead_s)
        fe.append(following_phase_error(r["e_d_m"]))
        md.append(float(np.mean(r["e_d_m"])))
    fe = np.array(fe)
    return {"following_error_m": float(np.nanmean(fe)) if np.any(np.isfinite(fe)) else float("nan"),
            "never_followed": int(np.sum(~np.isfinite(fe))), "episodes": len(fe), "mean_e_d_m": float(np.mean(md))}


def rollout_formation(policy_fn, dynamics: str, n_uav: int, duration_s: float = 400.0, path=None,
                      radius_m: float | None = None, lookahead_s: float | None = None) -> dict:
    """The mission scenario (Section VI-A): ``n_uav`` UAVs fly the SAME policy, each following its
    eq. (10)-(12) VFT (uniform ``beta_i``, ``r_f = 20 m``) of the virtual leader on ``path``
    (default :func:`companion.awpf.paths.mission_path`, at 16 m/s for ``paper`` and
    ``FIXEDWING_MISSION_SPEED_MPS`` for ``fixedwing``).

    ``paper``: UAVs start at rest at Section VI-A's positions (more on the same grid for P > 5).
    ``fixedwing``: UAVs start airborne at cruise airspeed, heading like the leader, 40-80 m behind
    their VFTs and 5 m lower.

    Returns ``t_s [T]``, ``e_d_m [T, P]``, ``speed_mps [T, P]``, ``leader_speed_mps [T]`` and
    saturation counters (``commands``, ``saturations`` and, for ``fixedwing``, the extreme
    applied controls and airspeeds).
    """
    from companion.awpf.env import AwpfEnv, formation_starts

    radius_m = P.FORMATION_RADIUS_M if radius_m is None else radius_m
    if path is None:
        # the fixed wing cannot fly the paper's 16 m/s: its mission leader flies at cruise speed
        speed = FIXEDWING_MISSION_SPEED_MPS if dynamics == "fixedwing" else P.MISSION_SPEED_MPS
        path = P.mission_path(duration_s + 5.0, speed_mps=speed)
    betas = P.uniform_betas(n_uav)
    envs, obs = [], []
    for i in range(n_uav):
        env = AwpfEnv("awpf", dynamics, duration_s, radius_m, lookahead_s=lookahead_s, max_error_m=np.inf)
        opts = {"path": path, "beta_rad": float(betas[i])}
        if dynamics == "paper":
            opts["start_enu_m"] = np.array(formation_starts(n_uav)[i])
            opts["start_vel_enu_mps"] = np.zeros(3)
        else:
            v0 = path.velocity(0.0)
            u = v0 / np.linalg.norm(v0)
            vft0 = P.vft_positions(path.position(0.0), betas[i], radius_m)[0]
            back = 40.0 + 40.0 * i / max(n_uav - 1, 1)
            opts["start_enu_m"] = vft0 - back * np.array([u[0], u[1], 0.0]) - np.array([0.0, 0.0, 5.0])
            c = env.dyn.env.cruise_airspeed_mps
            opts["start_vel_enu_mps"] = c * np.array([u[0], u[1], 0.0]) / max(np.hypot(u[0], u[1]), 1e-9)
        o, _ = env.reset(seed=i, options=opts)
        envs.append(env)
        obs.append(o)
    t, e_d, e_v, speed, lead = [], [], [], [], []
    for k in range(envs[0].max_steps):
        acts = policy_fn(np.stack(obs))
        obs, ed, ev, sp = [], [], [], []
        for i, env in enumerate(envs):
            o, _, _, _, info = env.step(acts[i])
            obs.append(o)
            ed.append(info["e_d_m"])
            ev.append(info["e_v_mps"])
            sp.append(info["speed_mps"])
        t.append(envs[0].t_s)
        e_d.append(ed)
        e_v.append(ev)
        speed.append(sp)
        lead.append(float(np.linalg.norm(path.velocity(envs[0].t_s))))
    out = {"t_s": np.array(t), "e_d_m": np.array(e_d), "e_v_mps": np.array(e_v), "speed_mps": np.array(speed),
           "leader_speed_mps": np.array(lead),
           "commands": sum(e.dyn.commands for e in envs), "saturations": sum(e.dyn.saturations for e in envs)}
    if dynamics == "fixedwing":
        d = [e.dyn for e in envs]
        out.update(velocity_saturations=sum(x.velocity_saturations for x in d),
                   control_saturations=sum(x.control_saturations for x in d),
                   max_abs_bank_rad=max(x.max_abs_bank_rad for x in d),
                   max_load_factor=max(x.max_load_factor for x in d),
                   min_load_factor=min(x.min_load_factor for x in d),
                   max_thrust_n=max(x.max_thrust_n for x in d),
                   min_airspeed_mps=min(x.min_airspeed_mps for x in d),
                   max_airspeed_mps=max(x.max_airspeed_mps for x in d))
    return out


def rollout_formation_joint(policy_fn, n_uav: int = 5, duration_s: float = 400.0, path=None,
                            lookahead_s: float | None = None) -> dict:
    """FWPF-d-F on the mission scenario: the joint policy ``[1, 13 P] -> [1, 3 P]`` flies all UAVs."""
    from companion.awpf.env import FormationEnv, formation_starts

    path = path if path is not None else P.mission_path(duration_s + 5.0)
    env = FormationEnv(n_uav, duration_s)
    env.max_error_m = np.inf   # no divergence guard in evaluation
    if lookahead_s is not None:
        env.lookahead_s = float(lookahead_s)
    obs, _ = env.reset(seed=0, options={"path": path, "start_enu_m": np.array(formation_starts(n_uav))})
    t, e_d, speed, lead, done = [], [], [], [], False
    while not done:
        obs, _, term, trunc, info = env.step(policy_fn(obs[None])[0])
        t.append(env.t_s)
        e_d.append(info["e_d_m"])
        speed.append(info["speed_mps"])
        lead.append(float(np.linalg.norm(path.velocity(env.t_s))))
        done = term or trunc
    return {"t_s": np.array(t), "e_d_m": np.array(e_d), "speed_mps": np.array(speed),
            "leader_speed_mps": np.array(lead), "commands": env.dyn.commands, "saturations": env.dyn.saturations}


def actor_fn(actor):
    """Wrap a torch actor as a numpy ``policy_fn``."""
    import torch

    def f(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy().astype(np.float64)
    return f


# ---------------------------------------------------------------------------
# summaries and shipping
# ---------------------------------------------------------------------------

#: Short evaluation stored in the manifest and re-run by the tests: 5 UAVs on the mission path,
#: 100 s (paper) / 200 s (fixedwing: its chase lasts longer than 100 s).
SHORT_EVAL = {"paper": {"n_uav": 5, "duration_s": 100.0}, "fixedwing": {"n_uav": 5, "duration_s": 200.0}}


def short_evaluation(policy_fn, dynamics: str, lookahead_s: float | None) -> dict:
    """The manifest's short figure: following error and mean e_d over the whole run (always finite)."""
    cfg = SHORT_EVAL[dynamics]
    res = rollout_formation(policy_fn, dynamics, cfg["n_uav"], cfg["duration_s"], lookahead_s=lookahead_s)
    return dict(cfg, following_error_m=following_phase_error(res["e_d_m"]), mean_e_d_m=float(np.mean(res["e_d_m"])))


def formation_summary(res: dict) -> dict:
    """Figures of a formation rollout: following error (following phase), chase time, saturation share."""
    e = res["e_d_m"]
    worst = e.max(axis=1)
    k = following_phase_start(worst)
    out = {"following_error_m": following_phase_error(e),
           "chase_time_s": float("nan") if k is None else float(res["t_s"][k]),
           "max_following_error_m": float("nan") if k is None else float(e[k:].max()),
           "saturation_fraction": res["saturations"] / max(res["commands"], 1),
           "mean_e_d_last_100s_m": float(np.mean(e[res["t_s"] > res["t_s"][-1] - 100.0]))}
    if "e_v_mps" in res:
        out["mean_e_v_last_100s_mps"] = float(np.mean(res["e_v_mps"][res["t_s"] > res["t_s"][-1] - 100.0]))
    for key in ("velocity_saturations", "control_saturations"):
        if key in res:
            out[key.replace("saturations", "saturation_fraction")] = res[key] / max(res["commands"], 1)
    for key in ("max_abs_bank_rad", "max_load_factor", "min_load_factor", "max_thrust_n", "min_airspeed_mps",
                "max_airspeed_mps"):
        if key in res:
            out[key] = float(res[key])
    return out


def ship_policy(name: str, actor_file, policy_dir=None, commit: str = "unknown",
                formation_sizes=(3, 5, 8), duration_s: float = 400.0) -> dict:
    """Copy a trained ``actor.pt`` into ``policies/awpf_<name>.pt``, evaluate it, write its manifest entry
    and its torch-free ``awpf_<name>.npz`` export (:mod:`companion.awpf.numpy_actor`).

    Evaluation: the mission scenario with 3, 5 and 8 UAVs (``duration_s``) and the
    :data:`SHORT_EVAL` figure the tests reproduce.
    """
    import json
    import shutil
    from pathlib import Path


    policy_dir = Path(policy_dir) if policy_dir is not None else pol.POLICY_DIR
    policy_dir.mkdir(parents=True, exist_ok=True)
    dst = policy_dir / f"awpf_{name}.pt"
    shutil.copyfile(actor_file, dst)
    actor = pol.load_actor_file(dst)
    import torch
    meta = torch.load(dst, map_location="cpu", weights_only=True)["meta"]
    f = actor_fn(actor)
    dyn = meta["dynamics"]
    look = meta.get("lookahead_s")
    evals = {}
    for n in formation_sizes:
        evals[f"{n}_uav"] = formation_summary(rollout_formation(f, dyn, n, duration_s, lookahead_s=look))
    short = short_evaluation(f, dyn, look)
    all_heading = all_heading_error(f, dyn, look)
    from companion.awpf.env import DEFAULT_LOOKAHEAD_S, AwpfEnv
    entry = {"file": dst.name, "sha256": pol.sha256_file(dst), "variant": meta["variant"], "dynamics": dyn,
             "seed": meta["seed"], "episodes": meta["episodes"], "commit": commit,
             "train_wall_s": meta.get("wall_s"), "obs_dim": actor.obs_dim, "act_dim": actor.act_dim,
             "hidden": list(actor.hidden), "control_period_s": AwpfEnv("awpf", dyn, 10.0).dt_s,
             "vft_lookahead_s": float(look if look is not None else DEFAULT_LOOKAHEAD_S[dyn]),
             "evaluation": {"scenario": f"mission_path, {duration_s:.0f} s, uniform beta, r_f 20 m",
                            "formations": evals,
                            "all_heading": all_heading,
                            "short": short},
             "residual_mps": actor.residual_mps, "residual_base": actor.base, "headings": meta.get("headings", "outward"),
             "track_frame_needed": meta.get("headings", "outward") != "any"}
    mpath = policy_dir / "manifest.json"
    man = json.loads(mpath.read_text()) if mpath.is_file() else {"format": pol.MANIFEST_FORMAT, "policies": {}}
    man["policies"][name] = entry
    mpath.write_text(json.dumps(man, indent=2, sort_keys=True) + "\n")
    # the torch-free export the companions fly (companion.awpf.numpy_actor) must follow every re-ship,
    # else load_numpy_policy refuses it as stale
    export_actor(actor, policy_dir / f"awpf_{name}.npz", entry["sha256"])
    return entry
