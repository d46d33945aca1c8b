"""Signing overhead of the default mission (issue 13 must-show; ``scripts/bench_signing.py``).

"Default mission: same record, following error and real-time factor as before (within 5 %) with
signing and lockstep authentication on." The machine this runs on is shared, so a single on / off
comparison measures the load, not the signing. The benchmark therefore flies INTERLEAVED pairs:
for pair i it runs the mission with the default security (MAVLink 2 signing + HMAC lockstep, ``on``)
and with ``--no-signing`` (``off``), alternating which goes first, same scenario, seed and duration.

Per pair it reports: whether the two merged records are identical (:func:`record_digest`: SHA-256
over every array of ``mission.npz``, names and dtypes included), the mean following error of each,
and the flying wall time of each (``summary.json`` ``fly_wall_s``, from the first TICK to the last
DONE; the real-time factor is ``duration / fly_wall_s``) and the CPU time of the whole mission
(:func:`mission_cpu_s`: user + system of the launcher process, its router threads included, and of
every child it waited for: autopilots, companions, world, MUAV). Over the pairs: the median of the
on/off ratios (fly wall and CPU) with a 95 % bootstrap CI of that median (:func:`bootstrap_median_ci`,
fixed seed) and the geometric-mean ratio with a paired-t 95 % CI on the log ratios
(:func:`paired_log_t_ci`). CPU time is far less sensitive than wall time to the other sessions
sharing the machine (it does not count the time a process waits for a core), so it is the measure
of signing's cost on a loaded machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np

from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.mission.launcher import run

REPO_ROOT = Path(__file__).resolve().parents[2]
#: two-sided 97.5 % quantiles of Student's t for 1..30 degrees of freedom (paired-t CI).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)


def record_digest(run_dir: str | Path) -> str:
    """SHA-256 (hex, first 16 digits) of the merged record ``run_dir/mission.npz``: every array in
    name order, each as ``name``, ``dtype``, ``shape`` and its C-order bytes. Equal digests = equal records."""
    h = hashlib.sha256()
    with np.load(Path(run_dir) / "mission.npz", allow_pickle=False) as z:
        for name in sorted(z.files):
            a = np.ascontiguousarray(z[name])
            h.update(name.encode() + b"\0" + str(a.dtype).encode() + b"\0" + repr(a.shape).encode() + b"\0")
            h.update(a.tobytes())
    return h.hexdigest()[:16]


def bootstrap_median_ci(x, *, n_boot: int = 20000, seed: int = 13, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI (``level``) of the median of the 1-D sample ``x`` (resampled with
    replacement ``n_boot`` times, ``numpy.random.default_rng(seed)``)."""
    v = np.asarray(x, dtype=np.float64)
    if v.ndim != 1 or v.size < 2:
        raise ValueError(f"x: need a 1-D sample of at least 2, got shape {v.shape}")
    rng = np.random.default_rng(seed)
    med = np.median(v[rng.integers(0, v.size, size=(n_boot, v.size))], axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(med, a)), float(np.quantile(med, 1.0 - a))


def paired_log_t_ci(ratios) -> tuple[float, float, float]:
    """Geometric mean of the on/off ratios and its 95 % CI from a t interval on ``log(ratio)``
    (paired design: each ratio is one pair). Returns ``(gmean, low, high)``."""
    lr = np.log(np.asarray(ratios, dtype=np.float64))
    n = lr.size
    if n < 2:
        raise ValueError(f"ratios: need at least 2, got {n}")
    m, s = float(lr.mean()), float(lr.std(ddof=1))
    t = _T975[min(n - 1, len(_T975)) - 1]
    half = t * s / math.sqrt(n)
    return math.exp(m), math.exp(m - half), math.exp(m + half)


def cpu_times_s() -> tuple[float, float]:
    """``(self, children)``: user + system CPU seconds of this process (all threads) and of its
    waited-for children so far (``resource.getrusage``)."""
    me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, ch.ru_utime + ch.ru_stime


def mission_cpu_s(before: tuple[float, float], after: tuple[float, float]) -> float:
    """CPU seconds of one mission run in this process between two :func:`cpu_times_s` readings
    (the launcher's own plus every child reaped in between) (pure)."""
    return (after[0] - before[0]) + (after[1] - before[1])


def fly_pair(i: int, out: Path, *, scenario: str, duration_s: float | None, seed: int, uavs: int | None) -> dict:
    """Pair ``i``: ``on`` and ``off`` runs (``on`` first when ``i`` is even). Returns the pair's row."""
    row: dict = {"pair": i}
    order = ("on", "off") if i % 2 == 0 else ("off", "on")
    for mode in order:
        d = out / f"pair{i}-{mode}"
        argv = _mission_argv(scenario, d, mode, duration_s=duration_s, seed=seed, uavs=uavs)
        c0 = cpu_times_s()
        s = run(argv)
        cpu = mission_cpu_s(c0, cpu_times_s())
        row[mode] = {"status": s["status"], "digest": record_digest(d), "fe_mean_m": s["following_error_mean_m"],
                     "fly_wall_s": s["fly_wall_s"], "rtf": s["real_time_factor"], "signing": s.get("signing"),
                     "cpu_s": cpu, "load1": os.getloadavg()[0], "run_dir": str(d)}
    row["order"] = "/".join(order)
    return _pair_ratios(row)


def _pair_ratios(row: dict) -> dict:
    """Add ``identical``, ``ratio`` (fly wall on/off; None when a run failed: reported, not used) and
    ``cpu_ratio`` to a pair's row with its ``on`` and ``off`` runs."""
    on, off = row["on"], row["off"]
    row["identical"] = on["digest"] == off["digest"] != "-"
    won, woff = on["fly_wall_s"], off["fly_wall_s"]
    row["ratio"] = won / woff if won and woff else None
    con, coff = on["cpu_s"], off["cpu_s"]
    row["cpu_ratio"] = con / coff if con and coff and row["ratio"] is not None else None
    return row


def _mission_argv(scenario: str, d: Path, mode: str, *, duration_s, seed: int, uavs) -> list[str]:
    argv = [scenario, "--out", str(d), "--overwrite", "--quiet", "--no-plots", "--seed", str(seed)]
    if duration_s is not None:
        argv += ["--duration", str(duration_s)]
    if uavs is not None:
        argv += ["--uavs", str(uavs)]
    if mode == "off":
        argv.append("--no-signing")
    return argv


def fly_pair_concurrent(i: int, out: Path, *, scenario: str, duration_s: float | None, seed: int,
                        uavs: int | None, timeout_s: float = 1800.0) -> dict:
    """Pair ``i`` flown CONCURRENTLY: the ``on`` and ``off`` missions start together, each its own
    ``skyweave mission run`` process tree, and share the machine for their whole flight. Whatever
    else loads the machine loads both arms alike, so their ratio measures the signing and not the
    other sessions (the interleaved pairs of :func:`fly_pair` see different load). CPU per arm: the
    sum of its mission processes' own ``cpu_s`` records (:func:`process_cpu_s`: companions,
    autopilots, world, MUAV; the launcher and its router are not in it)."""
    procs, t_out = {}, {}
    first = ("on", "off") if i % 2 == 0 else ("off", "on")   # the start order alternates (an order effect
    for mode in first:                                       # shows as two groups of ratios)
        d = out / f"pair{i}-{mode}"
        cmd = [sys.executable, "-m", "sitl.cli", "mission", "run",
               *_mission_argv(scenario, d, mode, duration_s=duration_s, seed=seed, uavs=uavs)]
        procs[mode] = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    cpu = {}
    for mode, p in procs.items():
        try:
            _, err = p.communicate(timeout=timeout_s)       # bounded
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
        t_out[mode] = (err or b"").decode(errors="replace")[-500:]
    row: dict = {"pair": i, "order": f"concurrent, {first[0]} started first"}
    for mode in ("on", "off"):
        d = out / f"pair{i}-{mode}"
        try:
            s = json.loads((d / "summary.json").read_text())
        except (OSError, ValueError):
            s = {"status": f"failed: no summary ({t_out[mode].strip().splitlines()[-1:] or ['?']})"}
        per = process_cpu_s(d)
        cpu[mode] = per["companions"] + per["sitls"] + per["control"]
        row[mode] = {"status": s.get("status"), "digest": record_digest(d) if (d / "mission.npz").exists() else "-",
                     "fe_mean_m": s.get("following_error_mean_m"), "fly_wall_s": s.get("fly_wall_s"),
                     "rtf": s.get("real_time_factor"), "signing": s.get("signing"), "cpu_s": cpu[mode] or None,
                     "load1": os.getloadavg()[0], "run_dir": str(d)}
    return _pair_ratios(row)


def table(rows: list[dict]) -> str:
    f = lambda x, p=3: "-" if x is None else f"{x:.{p}f}"    # noqa: E731
    lines = ["| pair | order | record on = off (digest) | following error m on / off | fly wall s on / off | "
             "RTF on / off | on/off (wall) | CPU s on / off | on/off (CPU) | load (1 min) on / off |",
             "|---:|---|---|---|---|---|---:|---|---:|---|"]
    for r in rows:
        on, off = r["on"], r["off"]
        lines.append(f"| {r['pair']} | {r['order']} | {'yes' if r['identical'] else 'NO'} ({on['digest']}"
                     f"{'' if r['identical'] else ' / ' + off['digest']}) | {f(on['fe_mean_m'])} / "
                     f"{f(off['fe_mean_m'])} | {f(on['fly_wall_s'], 1)} / {f(off['fly_wall_s'], 1)} | "
                     f"{f(on['rtf'], 2)} / {f(off['rtf'], 2)} | {f(r['ratio'])}"
                     f"{'' if on['status'] == off['status'] == 'ok' else ' (' + on['status'] + ' / ' + off['status'] + ')'} | "
                     f"{f(on.get('cpu_s'), 1)} / {f(off.get('cpu_s'), 1)} | {f(r.get('cpu_ratio'))} | "
                     f"{f(on['load1'], 1)} / {f(off['load1'], 1)} |")
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    cpu = [r["cpu_ratio"] for r in rows if r.get("cpu_ratio") is not None]
    if len(ratios) >= 2:
        lines.append(f"| all | - | {sum(r['identical'] for r in rows)} of {len(rows)} identical | - | - | - | "
                     f"{ratio_stats(ratios)} | - | {ratio_stats(cpu) if len(cpu) >= 2 else '-'} | - |")
    return "\n".join(lines)


def claim(rows: list[dict], tol: float = 0.05) -> str:
    """What the pairs show for issue 13's "within 5 %" (records, wall, CPU), one paragraph ("" for < 2 pairs)."""
    ok = [r for r in rows if r["ratio"] is not None]
    if len(ok) < 2:
        return ""
    same = all(r["identical"] for r in rows)
    wlo, whi = bootstrap_median_ci([r["ratio"] for r in ok])
    cpu = [r["cpu_ratio"] for r in ok if r.get("cpu_ratio") is not None]
    clo, chi = bootstrap_median_ci(cpu) if len(cpu) >= 2 else (math.nan, math.nan)
    inside = lambda lo, hi: 1 - tol <= lo and hi <= 1 + tol    # noqa: E731
    parts = [f"Claim ({len(ok)} pairs): records {'identical in every pair (so the following error is the same)' if same else 'NOT identical'}."]
    if inside(wlo, whi):
        parts.append(f"Real-time factor within {tol:.0%}: shown on wall time (median CI {wlo:.3f}-{whi:.3f}).")
    else:
        where = ("straddles the bound" if wlo < 1 + tol < whi or wlo < 1 - tol < whi else
                 "lies outside it" if whi < 1 - tol or wlo > 1 + tol else "is wider")
        concurrent = all(str(r.get("order", "")).startswith("concurrent") for r in ok)
        why = ("both arms of a pair flew at the same time on the same cores, so this is the signing's cost, "
               "not a difference in load" if concurrent else
               "wall time on this shared machine carries the load of the other sessions (load column), which "
               "differs between the two runs of a pair")
        parts.append(f"Wall time: the median ratio's CI {wlo:.3f}-{whi:.3f} is not inside "
                     f"{1 - tol:.2f}-{1 + tol:.2f} ({where}); {why}.")
        if cpu and inside(clo, chi) and where == "lies outside it":
            parts.append(f"CPU time (the cost of signing, insensitive to waiting for a core): median CI "
                         f"{clo:.3f}-{chi:.3f}, within {tol:.0%}; the wall difference is more than the CPU explains "
                         "(load, or latency on the cycle's critical path): the real-time factor within 5 % is NOT "
                         "shown.")
        elif cpu and inside(clo, chi):
            parts.append(f"CPU time (the cost of signing, insensitive to waiting for a core): median CI "
                         f"{clo:.3f}-{chi:.3f}, within {tol:.0%}: the claim is made on CPU time.")
        elif cpu:
            parts.append(f"CPU time: median CI {clo:.3f}-{chi:.3f}: not within {tol:.0%} either.")
    return " ".join(parts)


def process_cpu_s(run_dir: str | Path) -> dict[str, float]:
    """CPU seconds per process role of one run folder (each process's own ``cpu_s`` in its part):
    ``companions`` (the sum over ``uav<i>.json``, the processes that sign), ``sitls`` (the autopilots'
    ``logs/sitl<i>.json``, which sign too; absent in runs before they recorded it), ``control`` (the world
    and the MUAV, which exchange no MAVLink and do the same work signed or not). Missing parts count as 0."""
    d, out = Path(run_dir), {"companions": 0.0, "sitls": 0.0, "control": 0.0}
    for f in sorted(d.glob("*.json")) + sorted(d.glob("logs/sitl*.json")):
        role = ("companions" if f.stem.startswith("uav") else "sitls" if f.stem.startswith("sitl") else
                "control" if f.stem in ("world", "muav") else None)
        if role is None:
            continue
        try:
            c = json.loads(f.read_text()).get("cpu_s")
        except (OSError, ValueError):
            continue
        if isinstance(c, (int, float)):
            out[role] += float(c)
    return out


def process_table(rows: list[dict]) -> str:
    """Per-pair CPU of the signing processes (companions) against the in-run control (world + MUAV):
    a machine-wide slowdown (load, frequency, cache) moves both; signing moves only the companions.
    ``normalised`` = companions on/off divided by control on/off."""
    f = lambda x: "-" if x is None else f"{x:.3f}"    # noqa: E731
    lines = ["| pair | order | companions CPU s on / off | on/off | autopilots CPU s on / off | on/off | "
             "control (world + MUAV) CPU s on / off | on/off | companions / autopilots normalised by control |",
             "|---:|---|---|---:|---|---:|---|---:|---|"]
    norm, norm_s = [], []
    for r in rows:
        on, off = process_cpu_s(r["on"]["run_dir"]), process_cpu_s(r["off"]["run_dir"])
        if not (on["companions"] and off["companions"] and on["control"] and off["control"]):
            continue
        rc, rw = on["companions"] / off["companions"], on["control"] / off["control"]
        rs = on["sitls"] / off["sitls"] if on["sitls"] and off["sitls"] else None
        norm.append(rc / rw)
        if rs is not None:
            norm_s.append(rs / rw)
        lines.append(f"| {r['pair']} | {r['order']} | {on['companions']:.1f} / {off['companions']:.1f} | {f(rc)} | "
                     f"{on['sitls']:.1f} / {off['sitls']:.1f} | {f(rs)} | "
                     f"{on['control']:.1f} / {off['control']:.1f} | {f(rw)} | "
                     f"{f(rc / rw)} / {f(None if rs is None else rs / rw)} |")
    if len(norm) < 2:
        return ""
    lines.append(f"| all | - | - | - | - | - | - | - | companions {ratio_stats(norm)}; autopilots "
                 f"{ratio_stats(norm_s) if len(norm_s) >= 2 else '- (not recorded)'} |")
    return "\n".join(lines)


def ratio_stats(ratios) -> str:
    """``median m (95 % bootstrap CI lo-hi); geometric mean g (paired-t 95 % CI lo-hi)`` of >= 2 ratios."""
    lo, hi = bootstrap_median_ci(ratios)
    g, glo, ghi = paired_log_t_ci(ratios)
    return (f"median {np.median(ratios):.3f} (95 % bootstrap CI {lo:.3f}-{hi:.3f}); geometric mean "
            f"{g:.3f} (paired-t 95 % CI {glo:.3f}-{ghi:.3f})")


NOTES = """\
`on`: the default (MAVLink 2 signing on every companion <-> autopilot link, lockstep GRANT/DONE with
an HMAC-SHA256 tag and sequence number); `off`: `--no-signing`. Pairs alternate which run goes first.
"record on = off": SHA-256 of every array of the merged `mission.npz` (`record_digest`). "on/off (wall)": the
ratio of the flying wall times (`fly_wall_s`, first TICK to last DONE; RTF = duration / fly wall).
"CPU s": user + system CPU seconds of the whole mission (the launcher with its router, every
autopilot, companion, the world and the MUAV; `getrusage` of the process and its reaped children),
start-up and shutdown included. The machine is shared (other sessions on 2 cores): the load column is
`os.getloadavg()` after each run; wall time includes waiting for a core, CPU time does not.
With `--concurrent` (order "concurrent, X started first"; the start order alternates) the two missions of a pair fly AT THE SAME TIME, so whatever
else loads the machine loads both arms alike (interleaved pairs see different load, and the first run
of a pair measured about 5 % dearer in every process, signing or not); "CPU s" is then the sum of the
mission processes' own records (companions, autopilots, world, MUAV; not the launcher and its router).
Logic: `sitl/mission/bench_signing.py`."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_signing.py", description="Interleaved on/off pairs of the default "
                                 "mission with signing + lockstep authentication on vs --no-signing.")
    ap.add_argument("--scenario", default="fixedwing")
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=None, help="fly this much of the scenario (default: all, 400 s)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--uavs", type=int, default=None)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "bench_signing")
    ap.add_argument("--concurrent", action="store_true",
                    help="fly each pair's on and off missions at the same time (both arms share the machine's "
                         "load; CPU then sums the processes' own records: companions, autopilots, world, MUAV)")
    ap.add_argument("--from-results", action="store_true",
                    help="fly nothing: tabulate the pairs already in OUT/results.json (a run cut short); the "
                         "page names the command without this flag")
    ap.add_argument("--resume", action="store_true",
                    help="keep the pairs already in OUT/results.json and fly only the missing ones up to "
                         "--pairs (split a long benchmark over several runs); the page names the command "
                         "without this flag")
    add_docs_flag(ap)
    a = ap.parse_args(argv)
    if a.pairs < 1:
        ap.error("--pairs: must be >= 1")
    a.out.mkdir(parents=True, exist_ok=True)
    have = (a.from_results or a.resume) and (a.out / "results.json").exists()
    rows = json.loads((a.out / "results.json").read_text()) if have else []
    if a.resume:    # a pair cut by a stop (the hold's timeout) is flown again, from the first such pair on
        cut = next((i for i, r in enumerate(rows) if "interrupted" in (r["on"]["status"], r["off"]["status"])), None)
        rows = rows if cut is None else rows[:cut]
    for i in range(a.pairs if a.from_results else len(rows), a.pairs):
        fly = fly_pair_concurrent if a.concurrent else fly_pair
        rows.append(fly(i, a.out, scenario=a.scenario, duration_s=a.duration, seed=a.seed, uavs=a.uavs))
        (a.out / "results.json").write_text(json.dumps(rows, indent=1, default=float))
        print(table(rows).splitlines()[2 + i], flush=True)
    if a.from_results or a.resume:
        argv = [x for x in (sys.argv[1:] if argv is None else argv) if x not in ("--from-results", "--resume")]
    text = table(rows)
    verdict = claim(rows)
    text = text + ("\n\n" + verdict if verdict else "")
    per_process = process_table(rows)
    if per_process:
        text += ("\n\nPer process (each process's own CPU seconds from its record part; the world and "
                 "the MUAV sign nothing and are the in-run control for machine-wide effects):\n\n" + per_process)
    print(text)
    if a.docs:
        cut = "" if len(rows) >= a.pairs else (f"\n\n**Cut short: {len(rows)} of the {a.pairs} pairs asked for "
                                               f"finished in the time available (tabulated with --from-results).**")
        write_bench_page(bench_page_path("signing"), "Signing overhead: the default mission, signing + lockstep "
                         "authentication on vs off", command_line(".venv/bin/python scripts/bench_signing.py", argv),
                         text, notes=NOTES + cut)
    ok = all(r["identical"] and r["on"]["status"] == r["off"]["status"] == "ok" for r in rows)
    return 0 if ok else 1
