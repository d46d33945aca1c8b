#!/usr/bin/env python3
"""Issue 15 item 3: AWPF vs the reference followers on held-out disturbance seeds (docs/bench/awpf_disturbed.md).

Evaluates every trained actor of ``scripts/train_awpf_disturbed.py`` (``--runs``/<variant>_s<seed>/actor.pt)
and the untrained followers (the analytic law, the tuned PD follower, the shipped calm-trained
``fixedwing`` actor) on the same held-out episodes (:mod:`companion.awpf.disturbed_eval`), prints the
table, writes a plot and, with ``--docs``, the page. Results are cached per controller in ``--cache``
(keyed by the actor file's SHA-256 and the episode seeds), so the command can run in pieces
(``--only``) under the shared lock and then regenerate the page from the cache (``--table-only``: no
rollouts, the cached controllers only)::

    flock /work/heavy.lock nice -n 5 .venv/bin/python scripts/eval_awpf_disturbed.py --only analytic pd shipped
    flock /work/heavy.lock nice -n 5 .venv/bin/python scripts/eval_awpf_disturbed.py --docs
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from companion.awpf import disturbed_eval as DE  # noqa: E402
from companion.awpf.evaluate import actor_fn  # noqa: E402
from companion.awpf.policy import MANIFEST_PATH, load_actor_file, read_manifest  # noqa: E402
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, measured_on_here, write_bench_page  # noqa: E402

log = logging.getLogger("eval_awpf_disturbed")

#: Learned variants (scripts/train_awpf_disturbed.py) and what the table calls them.
LEARNED: dict[str, str] = {
    "awpf": "AWPF, residual (reach + 1 m/s)",
    "awpf-plain": "AWPF, non-residual (plain actor)",
    "fwpf-d": "FWPF-d-S, residual",
    "fwpf-dv": "FWPF-dv-S, residual",
    "awpf-literal": "AWPF, paper-literal observation (current VFT, plain actor)",
}
BASELINES: dict[str, str] = {
    "analytic": "analytic law (u_ie(t+2 s) - u)/2 s",
    "analytic-L1": "analytic law, L = 1 s (headroom probe: a stiffer classical law)",
    "pd": "PD follower (kp 0.2 /s, kd 0)",
    "shipped": "shipped calm-trained fixedwing AWPF actor",
}
REFERENCE = "awpf"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def controllers(runs: Path) -> dict[str, tuple[str, object, str]]:
    """``key -> (group, controller factory, cache tag)``: learned ``<variant>_s<seed>`` and the baselines."""
    out: dict[str, tuple[str, object, str]] = {}
    out["analytic"] = ("analytic", lambda: DE.analytic_controller(), "analytic-L2")
    out["analytic-L1"] = ("analytic-L1", lambda: DE.analytic_controller(1.0), "analytic-L1")
    out["pd"] = ("pd", lambda: DE.pd_controller(), "pd-kp0.2-kd0")
    entry = read_manifest(MANIFEST_PATH)["policies"]["fixedwing"]
    shipped = MANIFEST_PATH.parent / entry["file"] if "file" in entry else MANIFEST_PATH.parent / "awpf_fixedwing.pt"
    out["shipped"] = ("shipped", lambda p=shipped: DE.actor_controller(actor_fn(load_actor_file(p))), _sha(shipped))
    for name in LEARNED:
        for d in sorted(runs.glob(f"{name}_s*")):
            f = d / "actor.pt"
            if not f.is_file() or not d.name[len(name) + 2:].isdigit():
                continue

            def make(f=f):
                actor = load_actor_file(f)
                import torch
                look = float(torch.load(f, weights_only=True)["meta"].get("lookahead_s", DE.ENV_LOOKAHEAD_S))
                return DE.actor_controller(actor_fn(actor), look)
            out[d.name] = (name, make, _sha(f))
    return out


def run_cached(key: str, make, tag: str, seeds, cache: Path) -> dict:
    f = cache / f"{key}.json"
    if f.is_file():
        c = json.loads(f.read_text())
        if c.get("tag") == tag and c.get("seeds") == list(seeds):
            return c
    log.info("evaluating %s on %d held-out episodes", key, len(seeds))
    r = DE.evaluate(make(), seeds)
    r["tag"] = tag
    cache.mkdir(parents=True, exist_ok=True)
    f.write_text(json.dumps(r))
    return r


def _fmt(iv: DE.Interval, digits: int = 3) -> str:
    if iv.n == 0:
        return "n/a"
    return f"{iv.mean:.{digits}f}" + ("" if not np.isfinite(iv.half_width) else f" ± {iv.half_width:.{digits}f}")


def build_table(results: dict[str, dict], groups: dict[str, str]) -> tuple[str, dict]:
    """Markdown table + summary dict. Learned groups: per-episode mean over training seeds; CI over seeds."""
    by_group: dict[str, list[dict]] = {}
    for key, r in results.items():
        by_group.setdefault(groups[key], []).append(r)
    summary = {}
    for g, rs in by_group.items():
        tail = np.array([r["tail_error_m"] for r in rs], dtype=np.float64)        # [seeds, episodes]
        fol = np.array([r["following_error_m"] for r in rs], dtype=np.float64)
        summary[g] = {"n_seeds": len(rs), "tail_per_episode": np.nanmean(tail, axis=0),
                      "seed_means": np.nanmean(tail, axis=1), "following": fol,
                      "never": int(np.sum(~np.isfinite(fol))), "cells": fol.size}
    ref = summary.get(REFERENCE)
    lines = ["| follower | training seeds | tail error m, mean ± 95 % CI | per training seed (tail, m) | "
             "following error m (phase mean) | never within 3 m | paired vs AWPF residual: other - AWPF, m (95 % CI) "
             "| AWPF better | p (t) | p (Wilcoxon) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    order = [g for g in list(LEARNED) + list(BASELINES) if g in summary]
    for g in order:
        s = summary[g]
        learned = g in LEARNED
        iv = DE.t_interval(s["seed_means"] if learned and s["n_seeds"] > 1 else s["tail_per_episode"])
        per_seed = ", ".join(f"{v:.2f}" for v in s["seed_means"]) if learned else "-"
        fol = DE.t_interval(s["following"].ravel())
        cmp_ = ("-", "-", "-", "-")
        if ref is not None and g != REFERENCE:
            pr = DE.paired_test(s["tail_per_episode"], ref["tail_per_episode"])
            cmp_ = (_fmt(pr.diff), f"{pr.n - pr.a_better}/{pr.n}",
                    f"{pr.p_t:.3g}", f"{pr.p_wilcoxon:.3g}")
        name = LEARNED.get(g) or BASELINES[g]
        ci_of = "over seeds" if learned and s["n_seeds"] > 1 else "over episodes"
        lines.append(f"| {name} | {s['n_seeds'] if learned else '-'} | {_fmt(iv)} ({ci_of}) | {per_seed} | "
                     f"{_fmt(fol)} | {s['never']}/{s['cells']} | " + " | ".join(cmp_) + " |")
    return "\n".join(lines), summary


def plot(summary: dict, path: Path) -> Path:
    order = [g for g in list(LEARNED) + list(BASELINES) if g in summary]
    means, hws = [], []
    for g in order:
        s = summary[g]
        iv = DE.t_interval(s["seed_means"] if g in LEARNED and s["n_seeds"] > 1 else s["tail_per_episode"])
        means.append(iv.mean)
        hws.append(0.0 if not np.isfinite(iv.half_width) else iv.half_width)
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.bar(range(len(order)), means, yerr=hws, capsize=4, color=["C0" if g in LEARNED else "C1" for g in order])
    ax.set_xticks(range(len(order)), order, rotation=20)
    ax.set_ylabel("tail following error, m (95 % CI)")
    ax.set_title("fixedwing point mass, disturbed held-out episodes")
    ax.set_yscale("log")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=Path, default=ROOT / "out/awpf_dist/runs")
    ap.add_argument("--cache", type=Path, default=ROOT / "out/awpf_dist/eval")
    ap.add_argument("--out", type=Path, default=ROOT / "out/awpf_dist/report")
    ap.add_argument("--episodes", type=int, default=len(DE.HELD_OUT_SEEDS))
    ap.add_argument("--only", nargs="+", default=None, help="evaluate only these keys (analytic, pd, shipped, "
                    "<variant>_s<seed>) and stop (no table)")
    ap.add_argument("--table-only", action="store_true", help="no rollouts: the table of the cached results only")
    ap.add_argument("--note-file", type=Path, nargs="+", default=[], help="markdown files appended to the page in "
                    "this order (the model description, the SITL table of scripts/awpf_sitl_gap.py --table, the verdict)")
    add_docs_flag(ap)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if not 1 <= a.episodes <= len(DE.HELD_OUT_SEEDS):
        print(f"error: --episodes: must be 1..{len(DE.HELD_OUT_SEEDS)}", file=sys.stderr)
        return 2
    seeds = DE.HELD_OUT_SEEDS[:a.episodes]
    ctl = controllers(a.runs)
    keys = list(ctl) if a.only is None else a.only
    for k in keys:
        if k not in ctl:
            print(f"error: --only: unknown controller {k!r}", file=sys.stderr)
            return 2
    if a.table_only:
        keys = [k for k in keys if (a.cache / f"{k}.json").is_file()
                and json.loads((a.cache / f"{k}.json").read_text()).get("tag") == ctl[k][2]]
        if not keys:
            print(f"error: --table-only: no cached result in {a.cache}", file=sys.stderr)
            return 2
    results = {k: run_cached(k, ctl[k][1], ctl[k][2], seeds, a.cache) for k in keys}
    if a.only is not None:
        return 0
    table, summary = build_table(results, {k: ctl[k][0] for k in keys})
    png = plot(summary, a.out / "awpf_disturbed.png")
    counts = ", ".join(f"{g} {s['n_seeds']}" for g, s in summary.items() if g in LEARNED)
    head = (f"Held-out episodes: {len(seeds)} (seeds {seeds[0]}-{seeds[-1]}), {DE.EPISODE_S:.0f} s each, following-phase starts (within 15 m of the slot); "
            f"tail = mean true e_d over the last {DE.TAIL_S:.0f} s. Training seeds per learned variant: {counts}.")
    short = [g for g in LEARNED if summary.get(g, {}).get("n_seeds", 0) < 5]
    if short:
        head = (f"**PARTIAL: fewer than 5 training seeds for {', '.join(short)}** (missing variants have no row; "
                "resume with `scripts/train_awpf_disturbed.py`, then rerun this command). " + head)
    print(head)
    print(table)
    if a.docs:
        notes = "\n\n".join(p.read_text().strip() for p in a.note_file)
        write_bench_page(bench_page_path("awpf_disturbed"), "AWPF under disturbances (issue 15 item 3)",
                         command_line("scripts/eval_awpf_disturbed.py", argv), head + "\n\n" + table, plots=[png],
                         notes=notes, measured_on=measured_on_here(), markdown=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
