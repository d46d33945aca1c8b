"""``skyweave campaign SPEC.toml``: run a campaign of lockstep missions, locally or on Ray.

Writes the campaign folder (:mod:`sitl.campaign.rows`), skips every run whose folder already holds
a complete ``summary.json`` (resume), runs the others ``--jobs`` at a time (default: the CPU count)
or as Ray tasks (``--ray auto|local|ADDRESS``), rewrites ``missions.parquet`` / ``points.parquet``
after every finished mission, then the plots (and ``docs/bench/campaign-<name>.md`` with
``--docs``). Ctrl-C / SIGTERM: running missions are stopped cleanly (their records saved, status
``interrupted``, rerun on the next start); every finished row stays in the tables; exit 130.
A spec error is one line ``error: <field>: <problem>``, exit 2; nothing runs.
"""

from __future__ import annotations

import calendar
import json
import logging
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

import tomli_w
from tqdm import tqdm

from companion.usage import UsageError, UsageParser, add_log_level_arg, bounded_int, guarded, setup_logging
from sitl.campaign import execute
from sitl.campaign.rows import CAMPAIGN_RUN_FILE, mission_args, read_row, run_dir, scenario_path
from sitl.campaign.spec import Campaign, load_spec, scenario_doc
from sitl.campaign.stats import aggregate
from sitl.campaign.tables import (markdown_points, mission_fields, param_columns, plot_campaign, point_fields,
                                  require_pyarrow, write_parquet)
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, measured_on_here, write_bench_page

log = logging.getLogger("skyweave.campaign")
REPO_ROOT = Path(__file__).resolve().parents[2]


def build_parser() -> UsageParser:
    ap = UsageParser(prog="skyweave campaign", description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", type=Path, help="campaign spec TOML (docs/campaigns.md)")
    ap.add_argument("--out", type=Path, default=None, help="campaign folder (default out/campaign/<name>)")
    ap.add_argument("--jobs", type=bounded_int(1, 4096), default=os.cpu_count() or 1,
                    help="missions at a time (local pool; with --ray local: its CPUs). Default: the CPU count")
    ap.add_argument("--ray", default=None, metavar="auto|local|ADDRESS",
                    help="run each mission as a Ray task: auto (a running cluster), local (a local Ray with "
                         "--jobs CPUs) or the cluster address; needs skyweave[cluster]")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="override the spec's mission.duration_s (seconds flown of each mission)")
    ap.add_argument("--points", default=None, metavar="I,J,...",
                    help="run only these point indices (a subset; run ids and folders are the full campaign's)")
    ap.add_argument("--seeds", type=bounded_int(1, 100_000), default=None, metavar="N",
                    help="run only the spec's first N seeds")
    ap.add_argument("--nice", type=bounded_int(0, 19), default=0, metavar="N",
                    help="run each mission under nice -n N (also on Ray workers, which do not inherit it)")
    ap.add_argument("--retry-failed", action="store_true", help="also rerun missions whose status is failed: ...")
    ap.add_argument("--dry-run", action="store_true", help="list the runs and their commands; run nothing")
    ap.add_argument("--report", action="store_true",
                    help="run nothing: rewrite the tables, plots (and --docs page) from the finished run folders")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    add_docs_flag(ap)
    add_log_level_arg(ap)
    return ap


def subset(c: Campaign, points: str | None, n_seeds: int | None) -> Campaign:
    """The campaign restricted to point indices ``points`` ("0,3") and its first ``n_seeds`` seeds;
    point ids are unchanged, so a subset's run folders are the full campaign's."""
    keep = c.points
    if points is not None:
        try:
            idx = [int(x) for x in points.split(",") if x.strip()]
        except ValueError:
            raise UsageError("--points", f"expected comma-separated point indices, got {points!r}") from None
        bad = [i for i in idx if not 0 <= i < len(c.points)]
        if not idx or bad:
            raise UsageError("--points", f"indices must be in 0..{len(c.points) - 1}, got {points!r}")
        keep = tuple(c.points[i] for i in sorted(set(idx)))
    seeds = c.seeds[:n_seeds] if n_seeds is not None else c.seeds
    return replace(c, points=keep, seeds=seeds)


def prepare_folder(c: Campaign, out: Path, spec_text: str, nice: int = 0) -> list:
    """Write ``campaign.json`` and each point's scenario; return the jobs of every run (in run order)."""
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    jobs, runs = [], []
    for pt in c.points:
        f = out / "scenarios" / f"{pt.point_id}.toml"
        f.write_bytes(tomli_w.dumps(scenario_doc(c, pt)).encode())
    for r in c.runs:
        args = mission_args(r, scenario_path(out, r), run_dir(out, r), c.mission)
        jobs.append(execute.Job(r, c, tuple(args), str(run_dir(out, r)), str(out / "logs" / f"{r.run_id}.log"),
                                c.mission.timeout_s, nice))
        runs.append({"run_id": r.run_id, "point_id": r.point.point_id, "seed": r.seed, "params": r.point.params,
                     "command": ["python", "-m", "sitl.cli", *args]})
    meta = {"name": c.name, "description": c.description, "design": c.design, "scenario": c.scenario,
            "mission": c.mission.__dict__, "seeds": list(c.seeds), "spec": spec_text,
            "points": [{"point_id": p.point_id, "index": p.index, "params": p.params, "sweep": p.sweep}
                       for p in c.points], "runs": runs}
    (out / "campaign.json").write_text(json.dumps(meta, indent=1))
    return jobs


def write_outputs(c: Campaign, out: Path, rows: dict[str, dict]) -> list[dict]:
    """Rewrite both Parquet tables from the rows (in run order); return the aggregates."""
    order = {r.run_id: i for i, r in enumerate(c.runs)}
    rs = sorted(rows.values(), key=lambda r: order.get(r["run_id"], 1 << 30))
    write_parquet(out / "missions.parquet", rs, mission_fields(c))
    aggs = aggregate(rs, param_columns(c))
    write_parquet(out / "points.parquet", aggs, point_fields(c))
    return aggs


def missions_span_s(out: Path, c: Campaign) -> float:
    """Wall seconds from the first mission's start to the last one's end (``campaign_run.json`` files)."""
    spans = []
    for r in c.runs:
        try:
            info = json.loads((run_dir(out, r) / CAMPAIGN_RUN_FILE).read_text())
            t0 = calendar.timegm(time.strptime(info["started_utc"], "%Y-%m-%dT%H:%M:%SZ"))
            spans.append((t0, t0 + float(info["wall_s"])))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return max(e for _, e in spans) - min(s for s, _ in spans) if spans else float("nan")


def docs_argv(argv: list[str] | None, out: Path, c: Campaign) -> list[str]:
    """The command that regenerates the docs page: ``argv`` without ``--report`` / ``--quiet`` and without
    ``--out`` when it is the default folder (the full command resumes, then writes the page)."""
    a = list(argv or [])
    for flag in ("--report", "--quiet"):
        a = [x for x in a if x != flag]
    if "--out" in a and (REPO_ROOT / "out" / "campaign" / c.name).resolve() == out:
        i = a.index("--out")
        del a[i:i + 2]
    return a


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    c = load_spec(args.spec, duration_s=args.duration)      # the whole campaign
    sub = subset(c, args.points, args.seeds)
    require_pyarrow()
    if args.ray is not None and not execute.ray_available():
        raise UsageError("--ray", "ray is not installed: pip install 'skyweave[cluster]'")
    out = (args.out or REPO_ROOT / "out" / "campaign" / c.name).resolve()
    # campaign.json and both tables always describe the WHOLE campaign (every finished mission, any
    # --points / --seeds subset's or earlier runs'); the subset only restricts what runs now
    all_jobs = prepare_folder(c, out, args.spec.read_text(), args.nice)
    wanted = {r.run_id for r in sub.runs}
    jobs = [j for j in all_jobs if j.run.run_id in wanted]
    rows: dict[str, dict] = {}
    todo = []
    for j in all_jobs:
        row = read_row(out, j.run, c)
        retry = j.run.run_id in wanted and row is not None and args.retry_failed and row["status"].startswith("failed")
        if row is not None and not retry:
            rows[j.run.run_id] = row
        elif j.run.run_id in wanted:
            todo.append(j)
    skipped = len(jobs) - len(todo)
    log.info("campaign %s: %d points x %d seeds = %d missions; %d complete (skipped), %d to run, %s", c.name,
             len(sub.points), len(sub.seeds), len(jobs), skipped, len(todo),
             f"ray {args.ray}" if args.ray else f"{args.jobs} at a time")
    if args.dry_run:
        for j in todo:
            sys.stdout.write(f"{j.run.run_id}  python -m sitl.cli {' '.join(j.args)}\n")
        return 0
    if args.report:
        todo = []
    load0 = measured_on_here()
    t0 = time.monotonic()
    interrupted = False
    # SIGINT too, explicitly: a process started in the background by a non-interactive shell (a CI
    # job, `cmd &`) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler
    old = {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGTERM, signal.SIGINT)}
    bar = tqdm(total=len(jobs), initial=skipped, unit="mission", disable=args.quiet, dynamic_ncols=True)
    try:
        it = execute.ray_pool(todo, args.ray, args.jobs) if args.ray else execute.local_pool(todo, args.jobs)
        for row in it:
            rows[row["run_id"]] = row
            write_outputs(c, out, rows)
            bar.set_postfix_str(f"{row['run_id']} {row['status']}", refresh=False)
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: stopping the running missions (their records are saved)")
        execute.stop_all()
    finally:
        bar.close()
        for s, h in old.items():
            signal.signal(s, h)
    for j in todo:          # missions that finished while the campaign stopped
        if j.run.run_id not in rows and (row := read_row(out, j.run, c)) is not None:
            rows[j.run.run_id] = row
    wall = time.monotonic() - t0
    aggs = write_outputs(c, out, rows) if rows else []
    plots = plot_campaign(c, aggs, out / "plots") if aggs else []
    table = markdown_points(c, aggs) if aggs else "(no finished mission)"
    sys.stdout.write(table + "\n")
    n_failed = sum(str(r["status"]).startswith("failed") for r in rows.values())
    log.info("campaign %s: %d/%d missions in the table (%d skipped as complete, %d failed), %.1f s wall; %s",
             c.name, len(rows), len(all_jobs), skipped, n_failed, wall, out)
    if args.docs and not interrupted and aggs:
        m = c.mission
        span = missions_span_s(out, c)
        notes = (f"Campaign `{c.name}` ({c.design}; spec `{args.spec}`): {len(c.points)} points x {len(c.seeds)} "
                 f"seeds = {len(all_jobs)} lockstep missions of the `{c.scenario}` scenario "
                 f"(model {m.model}, duration {m.duration_s or 'the scenario'} s); {len(rows)} of them in the table"
                 f"{' (the others not run yet: the same command resumes)' if len(rows) < len(all_jobs) else ''}. "
                 f"Wall time from the first mission's start to the last one's end: {span:.0f} s "
                 f"({'ray ' + args.ray if args.ray else f'--jobs {args.jobs}'}); mean per mission "
                 f"{sum(r['wall_s'] for r in rows.values()) / len(rows):.0f} s; "
                 f"load when this command started: {load0.split('; ', 2)[-1]}. "
                 f"P(collision) and P(loss) are per mission over the trials (missions that ran to a verdict), "
                 f"with Wilson 95 % intervals; UAV loss = a UAV's process lost or a ground impact. Following "
                 f"error: mean +- 95 % t-interval of the per-mission following-phase means. Tables: "
                 f"`{out.name}/missions.parquet`, `points.parquet`. How to read them: [campaigns](../campaigns.md).")
        write_bench_page(bench_page_path(f"campaign-{c.name}"), f"Campaign {c.name}: {c.description or c.name}",
                         command_line("skyweave campaign", docs_argv(argv, out, c)), table, plots=plots, notes=notes)
    return 130 if interrupted else 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    return guarded(lambda: run(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
