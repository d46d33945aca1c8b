#!/usr/bin/env python3
"""Issue 15 item 3: the disturbed AWPF training campaign (docs/bench/awpf_disturbed.md), resumable.

Trains every (seed, variant) of :data:`VARIANTS` in ``--out`` (default out/awpf_dist/runs/<variant>_s<seed>),
seed-major (all variants of seed 0, then seed 1, ...), so a stopped campaign has a balanced seed count.
One training process at a time (``scripts/train_awpf.py`` per run, in a subprocess). A run whose folder
holds ``actor.pt`` is done and skipped; an interrupted run restarts from its beginning (a run is a few
minutes). Run it at ``nice -n 19`` so that it takes only idle CPU::

    nice -n 19 .venv/bin/python scripts/train_awpf_disturbed.py --seeds 0 1 2 3 4 --episodes 50
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: name -> (env variant, train.RECIPES key, extra --set overrides). ``awpf-literal``: the paper-literal
#: observation (the CURRENT VFT in the VFT slot, look-ahead 0) with the paper's plain DDPG actor.
VARIANTS: dict[str, tuple[str, str, dict]] = {
    "awpf": ("awpf", "disturbed", {}),
    "fwpf-d": ("fwpf-d", "disturbed", {}),
    "fwpf-dv": ("fwpf-dv", "disturbed", {}),
    "awpf-plain": ("awpf", "disturbed-plain", {}),
    "awpf-literal": ("awpf", "disturbed-plain", {"lookahead_s": 0.0}),
}


def run_dir(out: Path, name: str, seed: int) -> Path:
    return out / f"{name}_s{seed}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", type=Path, default=ROOT / "out/awpf_dist/runs")
    ap.add_argument("--plan", nargs="+", default=None, metavar="VARIANT:SEED",
                    help="explicit run order (e.g. awpf:1 fwpf-d:0); default: seed-major over --seeds x --variants")
    ap.add_argument("--stop-at", default=None, help="UTC HH:MM: start no run after this time")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    plan = [(n, s) for s in a.seeds for n in a.variants]
    if a.plan:
        plan = []
        for item in a.plan:
            n, _, s = item.partition(":")
            if n not in VARIANTS or not s.isdigit():
                print(f"error: --plan: {item!r} is not VARIANT:SEED with VARIANT in {list(VARIANTS)}", file=sys.stderr)
                return 2
            plan.append((n, int(s)))
    for name, seed in plan:
        if True:
            d = run_dir(a.out, name, seed)
            if (d / "actor.pt").is_file():
                continue
            if a.stop_at and time.strftime("%H:%M", time.gmtime()) >= a.stop_at:
                logging.info("stop: %s UTC reached before %s seed %d", a.stop_at, name, seed)
                return 0
            variant, recipe, extra = VARIANTS[name]
            cmd = [sys.executable, str(ROOT / "scripts/train_awpf.py"), "--variant", variant, "--dynamics",
                   "fixedwing", "--recipe", recipe, "--seed", str(seed), "--episodes", str(a.episodes),
                   "--out", str(d), "--no-progress"]
            for k, v in extra.items():
                cmd += ["--set", f"{k}={v}"]
            t0 = time.perf_counter()
            r = subprocess.run(cmd, cwd=ROOT)
            logging.info("%s seed %d: rc %d, %.0f s wall", name, seed, r.returncode, time.perf_counter() - t0)
            if r.returncode:
                return r.returncode
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
