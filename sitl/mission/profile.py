"""Per-process CPU profile of one lockstep mission (``scripts/profile_mission.py``, issue 16 item 1).

Runs ``sitl.mission.launcher.run`` of a source tree (this one, or another checkout given with
``--tree``, e.g. a baseline worktree) in a subprocess, finds every process the launcher starts
(polling ``/proc`` every :data:`POLL_S`), attaches ``py-spy record --pid`` (sampling at
``--rate`` Hz, ``--nonblocking``: the target is never paused) and reads each process's CPU time
(``utime + stime`` of ``/proc/<pid>/stat``, all threads, Zenoh's included). Writes into the run
folder ``profile/``: one collapsed-stack file and one SVG flame graph per process, ``profile.json``
and ``profile.md`` (the per-kind and per-process tables: CPU-s, share, CPU-s per simulated second,
top 5 functions by own samples). The mission total is exact (``os.wait4`` of the launcher: it and
every child it reaped); a process's CPU is its last poll (at most :data:`POLL_S` before its exit).

py-spy sees Python frames only: CPU spent in native threads (Zenoh's Rust runtime) counts in the
CPU-s column but not in the samples. ``--baseline TREE`` profiles TREE first, then this tree, in
one invocation (before / after on the same machine state).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from sitl.docs_page import add_docs_flag, bench_page_path, command_line, describe_tree, write_bench_page
from sitl.mission.flamegraph import flame_svg, parse_collapsed, top_self
from sitl.mission.tree_run import start_mission, wait_mission
from sitl.physics_bench import raw_step_cpu_rate

log = logging.getLogger("skyweave.profile")

REPO_ROOT = Path(__file__).resolve().parents[2]
#: wall seconds between two scans of /proc for new mission processes and their CPU times
POLL_S: float = 0.1
CLK_TCK: int = os.sysconf("SC_CLK_TCK")
#: the module each kind of mission process runs (``python -m MODULE``)
KINDS = {"sitl.autopilot": "sitl", "sitl.lockstep_companion": "companion", "companion.companion_proc": "companion",
         "sitl.world": "world", "companion.muav": "muav"}
#: the launcher's progress bar (tqdm on stderr) opens with this when the flight begins
FLIGHT_MARK = b" UAVs, lockstep)"


def process_name(argv: list[str]) -> tuple[str, str]:
    """``(name, kind)`` of a mission process from its command line: ``("sitl3", "sitl")`` for
    ``python -m sitl.autopilot --instance 3``, ``("companion2", "companion")`` for ``--uav-id 2``,
    ``("world", "world")``, ``("muav", "muav")``; anything else ``("other", "other")``."""
    mod = argv[argv.index("-m") + 1] if "-m" in argv[:-1] else ""
    kind = KINDS.get(mod, "other")
    for flag in ("--uav-id", "--instance"):
        if kind in ("sitl", "companion") and flag in argv[:-1]:
            return f"{kind}{argv[argv.index(flag) + 1]}", kind
    return kind, kind


def read_stat(pid: int) -> tuple[int, float] | None:
    """``(ppid, CPU seconds user + system)`` of ``pid`` from ``/proc/<pid>/stat``; None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rindex(")") + 2:].split()
    return int(rest[1]), (int(rest[11]) + int(rest[12])) / CLK_TCK


@dataclass
class Watched:
    pid: int
    name: str
    kind: str
    cpu_s: float = 0.0
    startup_cpu_s: float = 0.0
    spy: subprocess.Popen | None = None
    raw: Path | None = None
    startup_raw: Path | None = None


@dataclass
class Watcher:
    """Finds the children of ``root_pid``, attaches py-spy to each and follows their CPU times."""

    root_pid: int
    out_dir: Path
    rate_hz: int
    procs: dict[int, Watched] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _old: list = field(default_factory=list)

    flying: bool = False

    def _spy(self, pid: int, raw: Path) -> subprocess.Popen:
        return subprocess.Popen([shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy"), "record",
                                "--pid", str(pid), "--rate", str(self.rate_hz), "--nonblocking", "--format", "raw",
                                "-o", str(raw)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)

    def attach(self, pid: int, name: str, kind: str) -> None:
        phase = "flight" if self.flying else "startup"
        raw = self.out_dir / f"{name}.{phase}.txt"
        self.procs[pid] = Watched(pid, name, kind, spy=self._spy(pid, raw), raw=raw)

    def start_flight(self) -> None:
        """The flight begins: note each process's start-up CPU, end its start-up sampling (SIGINT:
        py-spy writes its file) and sample the flight into a new file."""
        self.scan()
        self.flying = True
        for w in self.procs.values():
            w.startup_cpu_s, w.startup_raw = w.cpu_s, w.raw
            w.spy.send_signal(signal.SIGINT)
            w.raw = self.out_dir / f"{w.name}.flight.txt"
            old, w.spy = w.spy, self._spy(w.pid, w.raw)
            self._old.append(old)

    def scan(self) -> None:
        for pid, w in self.procs.items():
            st = read_stat(pid)
            if st is not None:
                w.cpu_s = st[1]
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit() or int(entry.name) in self.procs:
                continue
            st = read_stat(int(entry.name))
            if st is None or st[0] != self.root_pid:
                continue
            try:
                argv = Path(f"/proc/{entry.name}/cmdline").read_bytes().decode(errors="replace").split("\0")
            except OSError:
                continue
            name, kind = process_name(argv)
            if kind != "other":
                self.attach(int(entry.name), name, kind)

    def loop(self, flight_marker) -> None:
        """Scan every POLL_S; ``flight_marker()`` True once the launcher's flight has begun."""
        while not self._stop.wait(POLL_S):
            self.scan()
            if not self.flying and flight_marker():
                self.start_flight()

    def finish(self, wait_s: float = 30.0) -> None:
        """Stop polling; let every py-spy write its file (SIGINT the ones still running after ``wait_s``)."""
        self._stop.set()
        end = time.monotonic() + wait_s
        for spy in self._old + [w.spy for w in self.procs.values()]:
            try:
                spy.wait(max(end - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                spy.send_signal(signal.SIGINT)
                try:
                    spy.wait(10.0)
                except subprocess.TimeoutExpired:
                    spy.kill()


def profile_tree(tree: Path, mission_args: list[str], out: Path, rate_hz: int) -> dict:
    """Profile one mission of the launcher in ``tree``; returns the ``profile.json`` dict."""
    out.mkdir(parents=True, exist_ok=True)
    spy_dir = out / "profile"
    spy_dir.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    launcher, summary_file = start_mission(tree, mission_args + ["--no-plots"], out, out / "launcher.log")
    marker = out / "launcher.log"      # the launcher's progress bar appears when the flight begins
    flight_marker = lambda: FLIGHT_MARK in marker.read_bytes()  # noqa: E731
    watch = Watcher(launcher.pid, spy_dir, rate_hz)
    watch.attach(launcher.pid, "launcher", "launcher")
    th = threading.Thread(target=watch.loop, args=(flight_marker,), daemon=True)
    th.start()
    try:
        m = wait_mission(launcher, summary_file, tree, out / "launcher.log")
    finally:
        wall_s = time.perf_counter() - t0
        watch.finish()
        th.join(2.0)
    summary, total = m.summary, m.cpu_s
    launcher_cpu = total - sum(w.cpu_s for w in watch.procs.values() if w.kind != "launcher")
    watch.procs[launcher.pid].cpu_s = max(launcher_cpu, 0.0)    # itself + Zenoh router (the rest of wait4)
    sim_s = float(summary["duration_s"])
    rows, merged = [], {}

    def stacks_of(path):
        return parse_collapsed(path.read_text()) if path is not None and path.is_file() else Counter()

    for w in sorted(watch.procs.values(), key=lambda w: (w.kind, w.name)):
        flight, startup = stacks_of(w.raw), stacks_of(w.startup_raw)
        (spy_dir / f"{w.name}.flight.svg").write_text(flame_svg(flight, f"{w.name}: flight ({tree.name})"))
        (spy_dir / f"{w.name}.startup.svg").write_text(flame_svg(startup, f"{w.name}: start-up ({tree.name})"))
        m = merged.setdefault(w.kind, (Counter(), Counter()))
        m[0].update(flight)
        m[1].update(startup)
        rows.append({"name": w.name, "kind": w.kind, "cpu_s": w.cpu_s, "startup_cpu_s": w.startup_cpu_s,
                     "flight_cpu_s": w.cpu_s - w.startup_cpu_s, "samples": sum(flight.values()),
                     "top": top_self(flight), "top_startup": top_self(startup)})
    kinds = []
    for kind, (flight, startup) in merged.items():
        rs = [r for r in rows if r["kind"] == kind]
        cpu, fl = sum(r["cpu_s"] for r in rs), sum(r["flight_cpu_s"] for r in rs)
        kinds.append({"kind": kind, "processes": len(rs), "cpu_s": cpu, "flight_cpu_s": fl,
                      "startup_cpu_s": cpu - fl, "share": cpu / total if total else 0.0,
                      "flight_cpu_per_sim_s": fl / sim_s, "top": top_self(flight), "top_startup": top_self(startup)})
        (spy_dir / f"kind-{kind}.svg").write_text(flame_svg(flight, f"all {kind} processes: flight ({tree.name})"))
    kinds.sort(key=lambda k: -k["cpu_s"])
    return {"tree": str(tree), "mission_args": mission_args, "sim_s": sim_s, "wall_s": wall_s,
            "fly_wall_s": summary.get("fly_wall_s"), "startup_s": summary.get("startup_s"),
            "status": summary.get("status"), "total_cpu_s": total, "uavs": summary.get("uavs"),
            "flight_cpu_s": sum(r["flight_cpu_s"] for r in rows), "kinds": kinds, "processes": rows,
            "rate_hz": rate_hz}


def _top(top: list) -> str:
    return "; ".join(f"{f} {100 * s:.0f}%" for f, s in top)


def render(p: dict, raw_steps_per_s: float, label: str) -> str:
    """The markdown tables of one profile (:func:`profile_tree`'s dict) under the heading ``label``."""
    n = p["uavs"] or 0
    raw_cpu = n * 120.0 / raw_steps_per_s if raw_steps_per_s else float("nan")
    fl = p["flight_cpu_s"] / p["sim_s"]
    lines = [f"### {label}", "",
             f"{describe_tree(p['tree'])}: {n} UAVs, {p['sim_s']:.0f} s simulated, status {p['status']}; start-up "
             f"{p['startup_s']:.1f} s, flying {p['fly_wall_s']:.1f} s wall (under py-spy at {p['rate_hz']} Hz); "
             f"total CPU {p['total_cpu_s']:.1f} s, of which flight {p['flight_cpu_s']:.1f} s = {fl:.3f} CPU-s per "
             f"simulated s = {fl / raw_cpu:.1f}x raw JSBSim ({raw_cpu:.4f} CPU-s per simulated s for {n} UAVs)", "",
             "| kind | processes | CPU-s | start-up CPU-s | flight CPU-s | share | flight CPU-s per sim s | "
             "top 5 functions in flight (own samples, waits excluded) | top 3 at start-up |",
             "|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for k in p["kinds"]:
        lines.append(f"| {k['kind']} | {k['processes']} | {k['cpu_s']:.2f} | {k['startup_cpu_s']:.2f} | "
                     f"{k['flight_cpu_s']:.2f} | {100 * k['share']:.1f} % | {k['flight_cpu_per_sim_s']:.4f} | "
                     f"{_top(k['top'])} | {_top(k['top_startup'][:3])} |")
    lines += ["", "| process | CPU-s | start-up CPU-s | flight CPU-s | share | flight samples | top 5 functions in flight |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for r in p["processes"]:
        lines.append(f"| {r['name']} | {r['cpu_s']:.2f} | {r['startup_cpu_s']:.2f} | {r['flight_cpu_s']:.2f} | "
                     f"{100 * r['cpu_s'] / p['total_cpu_s']:.1f} % | {r['samples']} | {_top(r['top'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="profile_mission", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="fixedwing")
    ap.add_argument("--uavs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds (default %(default)s)")
    ap.add_argument("--model", choices=("jsbsim", "kinematic"), default="jsbsim")
    ap.add_argument("--rate", type=int, default=100, help="py-spy samples per second (default %(default)s)")
    ap.add_argument("--tree", type=Path, default=REPO_ROOT, help="source tree whose launcher runs (default: this one)")
    ap.add_argument("--baseline", type=Path, default=None, help="also profile this tree first (before / after)")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "profile")
    ap.add_argument("--report", action="store_true",
                    help="profile nothing: rewrite the tables (and --docs page) from OUT/profile.json")
    add_docs_flag(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.report:
        return _report(args, argv)
    mission = [args.scenario, "--uavs", str(args.uavs), "--duration", str(args.duration), "--model", args.model,
               "--allow-unobservable"]
    raw = raw_step_cpu_rate()
    runs = []
    if args.baseline is not None:
        runs.append(("before", args.baseline.resolve()))
    runs.append(("after" if args.baseline is not None else "profile", args.tree.resolve()))
    parts, results, plots = [], {}, []
    for label, tree in runs:
        log.info("profiling %s (%s)", label, tree)
        p = profile_tree(tree, mission, args.out / label, args.rate)
        results[label] = p
        parts.append(render(p, raw, f"{label}: {tree.name}"))
        plots += [args.out / label / "profile" / f"kind-{k['kind']}.svg" for k in p["kinds"]]
    load = os.getloadavg()[0]
    table = _table(raw, load, parts)
    print(table)
    (args.out / "profile.md").write_text(table + "\n")
    (args.out / "profile.json").write_text(json.dumps({"raw_steps_per_s": raw, "load_at_end": load,
                                                       "runs": results}, indent=1))
    _write_docs(args, argv, [label for label, _ in runs], plots, table)
    return 0


def _table(raw: float, load: float, parts: list[str]) -> str:
    head = (f"raw JSBSim: {raw:,.0f} steps per CPU-s; load average {load:.1f} at the end; "
            f"CPU-s = user + system of the process (all threads); samples = py-spy's non-idle Python samples")
    return head + "\n\n" + "\n\n".join(parts)


def _report(args, argv) -> int:
    """``--report``: the tables (and the page) again from ``OUT/profile.json``, nothing profiled."""
    try:
        d = json.loads((args.out / "profile.json").read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"error: --report: no readable {args.out / 'profile.json'} ({exc})") from None
    runs, parts, plots = d["runs"], [], []
    for label, p in runs.items():
        parts.append(render(p, d["raw_steps_per_s"], f"{label}: {Path(p['tree']).name}"))
        plots += [args.out / label / "profile" / f"kind-{k['kind']}.svg" for k in p["kinds"]]
    table = _table(d["raw_steps_per_s"], d.get("load_at_end", float("nan")), parts)
    print(table)
    (args.out / "profile.md").write_text(table + "\n")
    _write_docs(args, [a for a in (sys.argv[1:] if argv is None else argv) if a != "--report"], list(runs), plots,
                table)
    return 0


def _write_docs(args, argv, labels: list[str], plots: list[Path], table: str) -> None:
    if args.docs:
        flat = []
        for label in labels:        # docs: one flame graph per kind, named by run
            for src in [pl for pl in plots if pl.parent.parent.name == label]:
                dst = args.out / "docs_plots" / f"{label}-{src.stem.removeprefix('kind-')}.svg"
                dst.parent.mkdir(exist_ok=True)
                shutil.copyfile(src, dst)
                flat.append(dst)
        write_bench_page(bench_page_path("profile"), "Per-process CPU profile of one lockstep mission",
                         command_line(".venv/bin/python scripts/profile_mission.py", argv), table, plots=flat)
