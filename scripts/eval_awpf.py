#!/usr/bin/env python3
"""Evaluate AWPF and its reference algorithms (paper Fig. 8, Fig. 9, Fig. "v", Section VI-A) and ship policies.

Reads the training runs ``<runs>/<variant>_<dynamics>_s<seed>/`` written by scripts/train_awpf.py,
evaluates each final actor on the mission scenario (virtual leader on
``companion.awpf.paths.mission_path``, 5 UAVs with eq. (10)-(12) VFTs, 400 s, starting at rest at
Section VI-A's positions; FWPF-d-F flies its joint formation policy) and prints:

* a table per variant: seeds, episodes to convergence (first episode after which the 10-episode
  moving average of the return stays within 5 % of its final value), mean following error in the
  following phase (e_d < 3 m, Section VI-A) - mean and spread over seeds, training wall time;
* for --fixedwing-run: the following error of 3, 5 and 8 UAVs flying the same policy, with the
  share of saturated commands and the extreme applied controls against the envelope limits.

Plots into --out: fig8_reward.png, fig9_error.png, figv_velocity.png (and fixedwing_formations.png).
``--ship NAME=RUN_DIR`` copies RUN_DIR/actor.pt into companion/awpf/policies/awpf_NAME.pt and writes
its manifest entry (with the evaluation figures and the current git commit).

    .venv/bin/python scripts/eval_awpf.py --seeds 0 1 2
    .venv/bin/python scripts/eval_awpf.py --seeds 0 --ship paper=out/awpf/runs/awpf_paper_s0 \
        --ship fixedwing=out/awpf/runs/awpf_fixedwing_s0:100
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from companion.awpf import evaluate as E  # noqa: E402
from companion.awpf.policy import load_actor_file  # noqa: E402

LABEL = {"awpf": "AWPF", "fwpf-d": "FWPF-d-S", "fwpf-dv": "FWPF-dv-S", "fwpf-d-f": "FWPF-d-F"}


def read_log(run: Path) -> dict:
    with open(run / "log.csv") as f:
        rows = list(csv.DictReader(f))
    out = {"return": np.array([float(r["return"]) for r in rows]),
           "wall_s": float(rows[-1]["wall_s"]) if rows else float("nan")}
    ev = []
    if (run / "eval.csv").is_file():
        with open(run / "eval.csv") as f:
            ev = list(csv.DictReader(f))
    out["eval_episode"] = np.array([int(r["episode"]) for r in ev], dtype=np.int64)
    out["eval_return"] = np.array([float(r["return"]) for r in ev])
    return out


def actor_meta(path: Path) -> dict:
    import torch
    return torch.load(path, map_location="cpu", weights_only=True)["meta"]


def eval_run(run: Path, variant: str, duration_s: float) -> dict:
    actor = load_actor_file(run / "actor.pt")
    look = actor_meta(run / "actor.pt").get("lookahead_s")  # the final actor of every run
    f = E.actor_fn(actor)
    if variant == "fwpf-d-f":
        res = E.rollout_formation_joint(f, 5, duration_s, lookahead_s=look)
    else:
        res = E.rollout_formation(f, "paper", 5, duration_s, lookahead_s=look)
    return res


def checkpoint_actor(run: Path, episode: int) -> Path:
    """Write ``run/actor_epEPISODE.pt`` (shipped format) from ``run/ckpt_EPISODE.pt`` and return its path."""
    import torch
    from companion.awpf.train import save_actor
    actor = load_actor_file(run / "actor.pt")
    meta = actor_meta(run / "actor.pt")
    actor.load_state_dict(torch.load(run / f"ckpt_{episode:04d}.pt", map_location="cpu", weights_only=True)["actor"])
    dst = run / f"actor_ep{episode}.pt"
    save_actor(actor, dst, dict(meta, checkpoint_episode=episode))
    return dst


def reach_law_actor(dynamics: str):
    """An actor whose residual is exactly 0: the reach law ``(u_ie(t + L) - u) / L`` through the action box."""
    from companion.awpf.env import DEFAULT_LOOKAHEAD_S, AwpfEnv
    from companion.awpf.networks import Actor
    v = AwpfEnv("awpf", dynamics, 10.0).action_space.high.astype(np.float64)
    return Actor(13, 3, -v, v, (8,), residual_mps=1.0, final_init=0.0, base="reach",
                 base_horizon_s=DEFAULT_LOOKAHEAD_S[dynamics])


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent.parent).stdout.strip()
    except Exception:
        return "unknown"


def print_fixedwing_table(title: str, fw: dict, duration_s: float) -> None:
    """The 3/5/8-UAV fixedwing table from formation summaries keyed "3_uav", "5_uav", "8_uav"."""
    from companion.envelope import load_envelope
    env = load_envelope()
    print(f"\nfixedwing AWPF ({title}), mission path at 25 m/s, {duration_s:.0f} s, the same policy per UAV")
    print("| UAVs | following error m | max in phase m | chase s | e_d / e_v last 100 s | saturated commands | "
          "max bank deg (limit) | n range (limits) | max thrust N (limit) | airspeed m/s (band) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for key, s in fw.items():
        print(f"| {key.split('_')[0]} | {fmt(s['following_error_m'])} | {fmt(s['max_following_error_m'])} | "
              f"{fmt(s['chase_time_s'], 1)} | {fmt(s['mean_e_d_last_100s_m'])} m / {fmt(s.get('mean_e_v_last_100s_mps', float('nan')))} m/s | "
              f"{100 * s['saturation_fraction']:.1f} % | {np.degrees(s['max_abs_bank_rad']):.1f} "
              f"({np.degrees(env.max_bank_rad):.0f}) | {s['min_load_factor']:.2f}-{s['max_load_factor']:.2f} "
              f"({env.min_load_factor:.1f}-{env.max_load_factor:.1f}) | {s['max_thrust_n']:.1f} ({env.max_thrust_n:.1f}) | "
              f"{s['min_airspeed_mps']:.1f}-{s['max_airspeed_mps']:.1f} ({env.min_airspeed_mps:.1f}-{env.max_airspeed_mps:.1f}) |")


def fmt(x: float, d: int = 2) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.{d}f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default="out/awpf", help="folder holding the training runs")
    ap.add_argument("--out", default="out/awpf/eval", help="output folder for plots and results.json")
    ap.add_argument("--variants", nargs="+", default=["awpf", "fwpf-d", "fwpf-dv", "fwpf-d-f"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--duration", type=float, default=400.0, help="mission evaluation length, s")
    ap.add_argument("--reach-baseline", action="store_true",
                    help="also evaluate the residual base alone (reach law (u_ie(t+L) - u)/L, no network)")
    ap.add_argument("--fixedwing-run", default=None, help="run dir of a fixedwing AWPF policy (3/5/8 UAV table)")
    ap.add_argument("--ship", action="append", default=[], metavar="NAME=RUN_DIR[:EPISODE]",
                    help="ship RUN_DIR/actor.pt (or a given .pt file, or with :EPISODE the actor of "
                         "RUN_DIR/ckpt_EPISODE.pt) as policy NAME (paper, fixedwing) into companion/awpf/policies")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = Path(a.runs)
    results: dict = {"variants": {}}

    fig8, ax8 = plt.subplots(figsize=(7, 4))
    fig9, ax9 = plt.subplots(figsize=(7, 4))
    figv, axv = plt.subplots(figsize=(7, 4))
    lead_plotted = False
    rows = []
    for v in a.variants:
        per = []
        rets = []
        e_t, s_t = [], []
        for seed in a.seeds:
            run = runs / f"{v}_paper_s{seed}"
            if not (run / "actor.pt").is_file():
                continue
            log = read_log(run)
            res = eval_run(run, v, a.duration)
            summ = E.formation_summary(res)
            ah = E.all_heading_error(E.actor_fn(load_actor_file(run / "actor.pt")), "paper",
                                     actor_meta(run / "actor.pt").get("lookahead_s")) if v != "fwpf-d-f" else {}
            summ["all_heading_error_m"] = ah.get("following_error_m", float("nan"))
            conv = E.episodes_to_convergence(log["return"]) if len(log["return"]) >= 10 else float("nan")
            conv_ev = (E.episodes_to_convergence_eval(log["eval_episode"], log["eval_return"])
                       if len(log["eval_return"]) >= 10 else float("nan"))
            per.append({"seed": seed, "episodes": len(log["return"]), "convergence_episode": conv,
                        "convergence_episode_eval": conv_ev,
                        "train_wall_s": log["wall_s"], **summ})
            rets.append(log["return"])
            e_t.append(res["e_d_m"].mean(axis=1))
            s_t.append(res["speed_mps"].mean(axis=1))
            if not lead_plotted:
                axv.plot(res["t_s"], res["leader_speed_mps"], "k--", lw=1, label="virtual leader")
                lead_plotted = True
            t = res["t_s"]
        if not per:
            continue
        n = min(len(r) for r in rets)
        R = np.array([r[:n] for r in rets])
        ep = np.arange(1, n + 1)
        ax8.plot(ep, R.mean(0), label=LABEL[v])
        ax8.fill_between(ep, R.min(0), R.max(0), alpha=0.2)
        ax9.plot(t, np.mean(e_t, 0), label=LABEL[v])
        axv.plot(t, np.mean(s_t, 0), label=LABEL[v])
        fe = np.array([p["following_error_m"] for p in per])
        cv = np.array([p["convergence_episode"] for p in per], dtype=float)
        cve = np.array([p["convergence_episode_eval"] for p in per], dtype=float)
        wall = np.array([p["train_wall_s"] for p in per])
        row = {"variant": LABEL[v], "seeds": len(per), "conv_mean": float(np.nanmean(cv)), "conv_max": float(np.nanmax(cv)),
               "conv_eval_mean": float(np.nanmean(cve)) if np.any(np.isfinite(cve)) else float("nan"),
               "conv_eval_max": float(np.nanmax(cve)) if np.any(np.isfinite(cve)) else float("nan"),
               "conv_eval_seeds": [float(x) for x in cve],
               "err_mean": float(np.nanmean(fe)), "err_sd": float(np.nanstd(fe)),
               "err_seeds": [float(x) for x in fe], "chase_s": float(np.nanmean([p["chase_time_s"] for p in per])),
               "wall_mean_s": float(np.mean(wall)), "never_followed": int(np.sum(~np.isfinite(fe))),
               "all_heading": float(np.nanmean([p["all_heading_error_m"] for p in per]))
               if any(np.isfinite(p["all_heading_error_m"]) for p in per) else float("nan"),
               "ed_last": float(np.mean([p["mean_e_d_last_100s_m"] for p in per])),
               "ev_last": float(np.mean([p.get("mean_e_v_last_100s_mps", np.nan) for p in per]))}
        rows.append(row)
        results["variants"][v] = {"summary": row, "per_seed": per}

    ax8.set(xlabel="episode", ylabel="episode reward", title="Fig. 8: reward per episode (mean, min-max over seeds)")
    ax8.set_yscale("symlog")
    ax9.set(xlabel="t (s)", ylabel="mean following error e_d (m)", title="Fig. 9: average following error, 5 UAVs",
            yscale="log")
    axv.set(xlabel="t (s)", ylabel="mean UAV speed (m/s)", title="Fig. v: velocity profile, 5 UAVs")
    for ax in (ax8, ax9, axv):
        ax.legend()
        ax.grid(alpha=0.3)
    for fig, name in ((fig8, "fig8_reward.png"), (fig9, "fig9_error.png"), (figv, "figv_velocity.png")):
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)

    print(f"\nAWPF and reference algorithms, paper dynamics, mission scenario 5 UAVs {a.duration:.0f} s "
          f"(following phase: e_d < 3 m)")
    print("convergence: first episode after which the 10-point moving average of the return stays within 5 % "
          "of its final value; 'eval' = on the noise-free greedy evaluation return (fixed seeded path and start, "
          "eval.csv), 'train' = on the noisy training return (random path per episode)")
    print("| algorithm | seeds | convergence eval: mean / max (per seed) | convergence train: mean / max | "
          "following error m (mean +- sd) | per seed | chase s | e_d / e_v last 100 s | all-heading check m | "
          "train wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['variant']} | {r['seeds']} | {fmt(r['conv_eval_mean'], 0)} / {fmt(r['conv_eval_max'], 0)} "
              f"({', '.join(fmt(x, 0) for x in r['conv_eval_seeds'])}) | {fmt(r['conv_mean'], 0)} / {fmt(r['conv_max'], 0)} | "
              f"{fmt(r['err_mean'])} +- {fmt(r['err_sd'])} | {', '.join(fmt(x) for x in r['err_seeds'])} | "
              f"{fmt(r['chase_s'], 0)} | {fmt(r['ed_last'])} m / {fmt(r['ev_last'])} m/s | {fmt(r['all_heading'])} | "
              f"{fmt(r['wall_mean_s'], 0)} |")
    print("all-heading check: mean following error of one UAV on 20 seeded random paths with every mean track "
          "(companion.awpf.evaluate.ALL_HEADING_SEEDS, far starts, 100 s)")

    if a.reach_baseline:
        print("\nreach law alone, (u_ie(t+L) - u)/L = the residual actors' base with a zero residual (no DDPG):")
        for dyn, n_list in (("paper", (5,)), ("fixedwing", (3,))):
            for n in n_list:
                f = E.actor_fn(reach_law_actor(dyn))
                look = 1.0 if dyn == "paper" else 2.0
                s_ = E.formation_summary(E.rollout_formation(f, dyn, n, a.duration, lookahead_s=look))
                print(f"  {dyn}, {n} UAVs, L = {look:.0f} s: following error {fmt(s_['following_error_m'], 3)} m, "
                      f"chase {fmt(s_['chase_time_s'], 1)} s, e_d last 100 s {fmt(s_['mean_e_d_last_100s_m'], 3)} m")
                results.setdefault("reach_baseline", {})[f"{dyn}_{n}_uav"] = s_

    if a.fixedwing_run:
        src = Path(a.fixedwing_run)
        src = src if src.suffix == ".pt" else src / "actor.pt"
        f = E.actor_fn(load_actor_file(src))
        fw = {}
        fig, ax = plt.subplots(figsize=(7, 4))
        for n in (3, 5, 8):
            res = E.rollout_formation(f, "fixedwing", n, a.duration, lookahead_s=actor_meta(src).get("lookahead_s"))
            fw[f"{n}_uav"] = E.formation_summary(res)
            ax.plot(res["t_s"], res["e_d_m"].mean(axis=1), label=f"{n} UAVs")
        ax.set(xlabel="t (s)", ylabel="mean following error (m)", yscale="log", title="fixedwing AWPF formations")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "fixedwing_formations.png", dpi=120)
        print_fixedwing_table(str(src), fw, a.duration)
        results["fixedwing"] = fw

    for item in a.ship:
        name, _, run = item.partition("=")
        run, _, ckpt = run.partition(":")
        src = Path(run) if run.endswith(".pt") else Path(run) / "actor.pt"
        if ckpt:   # RUN_DIR:EPISODE -> the actor of checkpoint ckpt_EPISODE.pt
            src = checkpoint_actor(Path(run), int(ckpt))
        entry = E.ship_policy(name, src, commit=git_commit(), duration_s=a.duration)
        print(f"\nshipped {name}: {entry['file']} sha256 {entry['sha256'][:12]}..., "
              f"5-UAV following error {entry['evaluation']['formations']['5_uav']['following_error_m']:.3f} m")
        ah = entry["evaluation"]["all_heading"]
        print(f"  all-heading check ({ah['episodes']} seeded single-UAV episodes, every mean track): following error "
              f"{fmt(ah['following_error_m'], 3)} m, never followed {ah['never_followed']}, mean e_d {fmt(ah['mean_e_d_m'], 2)} m")
        if entry["dynamics"] == "fixedwing":
            print_fixedwing_table(f"shipped {name} ({src})", entry["evaluation"]["formations"], a.duration)
        results.setdefault("shipped", {})[name] = entry
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    print(f"\nplots and results.json in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
