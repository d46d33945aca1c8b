#!/usr/bin/env python3
"""Issue 15 item 3, sim-to-SITL gap: a disturbed-trained AWPF actor flown in the JSBSim lockstep mission.

Flies ``fixedwing_wind`` (5 UAVs, 400 s, JSBSim Milspec turbulence, 6 m/s crosswind, 1 m GPS) through the
launcher with ``[follower] kind = "policy"``, ``actor_file = ACTOR`` (torch in the companions), and with
the scenario's default analytic follower (``deadbeat``), on the same mission seed, one mission per call
(``--only FOLLOWER:SEED``, so each lock hold flies one 400 s mission); summaries are cached in ``--cache``
and the last call (no ``--only``) prints the table (and writes it to ``--table``)::

    flock /work/heavy.lock nice -n 5 .venv/bin/python scripts/awpf_sitl_gap.py --actor out/awpf_dist/runs/awpf_s0/actor.pt --only awpf:0
    flock /work/heavy.lock nice -n 5 .venv/bin/python scripts/awpf_sitl_gap.py --actor ... --only deadbeat:0
    .venv/bin/python scripts/awpf_sitl_gap.py --actor ... --seeds 0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.scenario import load_scenario  # noqa: E402
from sitl.mission import launcher  # noqa: E402
from sitl.scenario_toml import scenario_to_toml  # noqa: E402

FIELDS = ("following_error_mean_m", "following_error_p95_m", "collision", "real_time_factor", "fly_wall_s")


def scenario_for(name: str, follower: str, seed: int, actor: Path):
    scn = load_scenario(name)
    fo = scn.follower
    if follower == "awpf":
        fo = dataclasses.replace(fo, kind="policy", actor_file=str(actor.resolve()))
    elif follower == "deadbeat":
        fo = dataclasses.replace(fo, kind="deadbeat")
    else:
        raise ValueError(f"follower: expected awpf or deadbeat, got {follower!r}")
    return dataclasses.replace(scn, seed=seed, follower=fo)


def fly(name: str, follower: str, seed: int, actor: Path, cache: Path, duration_s: float | None) -> dict:
    out = cache / f"{follower}_s{seed}"
    cache.mkdir(parents=True, exist_ok=True)
    toml = cache / f"{follower}_s{seed}.toml"
    toml.write_text(scenario_to_toml(scenario_for(name, follower, seed, actor), header_comment="awpf_sitl_gap"))
    argv = [str(toml), "--out", str(out), "--overwrite", "--quiet", "--no-plots"]
    if duration_s is not None:
        argv += ["--duration", str(duration_s)]
    s = launcher.run(argv)
    row = {k: (s.get(k) if isinstance(s, dict) else getattr(s, k, None)) for k in FIELDS}
    row.update(follower=follower, seed=seed, actor=str(actor), scenario=name)
    (cache / f"{follower}_s{seed}.json").write_text(json.dumps(row))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--actor", type=Path, required=True)
    ap.add_argument("--scenario", default="fixedwing_wind")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--only", default=None, metavar="FOLLOWER:SEED", help="fly one mission (awpf or deadbeat)")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--cache", type=Path, default=ROOT / "out/awpf_dist/sitl")
    ap.add_argument("--table", type=Path, default=None, help="also write the table (markdown) here")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if not a.actor.is_file():
        print(f"error: --actor: {a.actor} not found", file=sys.stderr)
        return 2
    if a.only:
        f, _, s = a.only.partition(":")
        if f not in ("awpf", "deadbeat") or not s.isdigit():
            print(f"error: --only: {a.only!r} is not awpf:SEED or deadbeat:SEED", file=sys.stderr)
            return 2
        print(json.dumps(fly(a.scenario, f, int(s), a.actor, a.cache, a.duration)))
        return 0
    lines = ["| follower | seed | following error mean / p95 m | collision | RTF |", "|---|---|---|---|---|"]
    for seed in a.seeds:
        for f in ("deadbeat", "awpf"):
            p = a.cache / f"{f}_s{seed}.json"
            if not p.is_file():
                lines.append(f"| {f} | {seed} | not flown | | |")
                continue
            r = json.loads(p.read_text())
            fe, p95 = r["following_error_mean_m"], r["following_error_p95_m"]
            rtf = r["real_time_factor"]
            label = "analytic (deadbeat)" if f == "deadbeat" else f"learned actor {Path(r['actor']).parent.name} (disturbed-trained)"
            lines.append(f"| {label} "
                         f"| {seed} | {fe:.2f} / {p95:.2f} | {'yes' if r['collision'] else 'no'} | "
                         f"{'n/a' if rtf is None else f'{rtf:.2f}'} |")
    pairs = []
    for seed in a.seeds:
        ps = [a.cache / f"{f}_s{seed}.json" for f in ("deadbeat", "awpf")]
        if all(p.is_file() for p in ps):
            d, l = (json.loads(p.read_text())["following_error_mean_m"] for p in ps)
            pairs.append(l - d)
    if pairs:
        lines.append("")
        lines.append(f"Learned minus analytic, following error, per flown seed: "
                     f"{', '.join(f'{x:+.2f}' for x in pairs)} m (mean {sum(pairs) / len(pairs):+.2f} m, "
                     f"{len(pairs)} seed(s); same mission seed, same turbulence and GPS draws).")
    text = "\n".join(lines)
    print(text)
    if a.table:
        a.table.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
