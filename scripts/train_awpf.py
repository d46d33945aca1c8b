#!/usr/bin/env python3
"""Train one AWPF / FWPF policy with DDPG (thin wrapper around companion.awpf.train).

Examples::

    .venv/bin/python scripts/train_awpf.py --variant awpf --dynamics paper --seed 0 --episodes 200
    .venv/bin/python scripts/train_awpf.py --variant awpf --dynamics fixedwing --seed 0 --episodes 200
    .venv/bin/python scripts/train_awpf.py --variant fwpf-d-f --seed 1 --out out/awpf/fwpf-d-f_paper_s1
    .venv/bin/python scripts/train_awpf.py --recipe plain --set residual_mps=30   # from-scratch variants

Writes log.csv, eval.csv, checkpoints and actor.pt into --out
(default out/awpf/<variant>_<dynamics>_s<seed>).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.awpf.train import RECIPES, DdpgConfig, train  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variant", default="awpf", choices=["awpf", "fwpf-d", "fwpf-dv", "fwpf-d-f"])
    ap.add_argument("--dynamics", default="paper", choices=["paper", "fixedwing"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--recipe", default="residual", choices=sorted(RECIPES),
                    help="DdpgConfig overrides of companion.awpf.train.RECIPES for the dynamics (default residual: "
                         "the shipped policies' recipe; plain: the first session's DDPG); --set overrides it")
    ap.add_argument("--out", default=None, help="output folder (default out/awpf/<variant>_<dynamics>_s<seed>)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="override any DdpgConfig field, e.g. --set noise_std=0.05 --set episode_s=200")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    out = a.out or f"out/awpf/{a.variant}_{a.dynamics}_s{a.seed}"
    kw = dict(variant=a.variant, dynamics=a.dynamics, seed=a.seed, episodes=a.episodes, out_dir=out,
              progress=not a.no_progress)
    names = {f.name for f in fields(DdpgConfig)}
    kw.update(RECIPES[a.recipe][a.dynamics])
    for item in a.set:
        k, _, v = item.partition("=")
        if k not in names:
            ap.error(f"--set: unknown DdpgConfig field {k!r}")
        kw[k] = json.loads(v)
        if k == "hidden":
            kw[k] = tuple(kw[k])
    res = train(DdpgConfig(**kw))
    last = res.evals[-1] if res.evals else {}
    print(f"trained {a.variant}/{a.dynamics} seed {a.seed}: {a.episodes} episodes in {res.wall_s:.1f} s wall; "
          f"last greedy eval following error {last.get('following_error_m', float('nan')):.3f} m -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
