"""Run a campaign's missions: a local pool of OS processes (default) or Ray tasks (``--ray``).

Each mission is ``python -m sitl.cli mission run ...`` (the launcher's public command line,
:func:`sitl.campaign.rows.mission_args`) in its own session (process group), so that a stop
reaches it only through :func:`stop_all` / the task's own interrupt: SIGINT, which the launcher
turns into a clean stop that saves every record (status ``interrupted``, rerun on resume). A
mission that outlives its ``timeout_s`` gets SIGINT, then :data:`KILL_AFTER_S`, then SIGKILL.
After the mission ends :func:`run_one` writes ``campaign_run.json`` (command, exit code, wall time,
host) into its run folder and returns the table row, computed where the mission ran.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from companion.usage import UsageError
from sitl.campaign.rows import CAMPAIGN_RUN_FILE, read_summary, record_sha256, summary_row
from sitl.campaign.spec import Campaign, Run

log = logging.getLogger("skyweave.campaign")

#: wall seconds a stopped mission has to save its records after SIGINT before SIGKILL (the launcher's
#: own stop grace is 15 s per child)
KILL_AFTER_S: float = 60.0

#: a local Ray's raylet must register within Ray's fixed 30 s; on a loaded machine it may not: tries
RAY_INIT_ATTEMPTS: int = 3

_live: dict[int, subprocess.Popen] = {}
_live_lock = threading.Lock()
_stopping = threading.Event()


@dataclass(frozen=True)
class Job:
    """What one mission needs, picklable (a Ray task argument)."""

    run: Run
    campaign: Campaign
    args: tuple                     #: the skyweave arguments (no interpreter: each host uses its own)
    run_dir: str
    log_path: str
    timeout_s: float
    nice: int = 0                   #: run the mission under ``nice -n`` (0: as the campaign)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _finish(p: subprocess.Popen, timeout_s: float) -> tuple[int, bool]:
    """Wait for ``p`` at most ``timeout_s`` (then SIGINT, :data:`KILL_AFTER_S`, SIGKILL): ``(rc, timed_out)``."""
    try:
        return p.wait(timeout=timeout_s), False
    except subprocess.TimeoutExpired:
        log.warning("mission pid %d ran past %.0f s: stopping it", p.pid, timeout_s)
    _signal_group(p, signal.SIGINT)
    try:
        return p.wait(timeout=KILL_AFTER_S), True
    except subprocess.TimeoutExpired:
        _signal_group(p, signal.SIGKILL)
        return p.wait(timeout=KILL_AFTER_S), True


def run_one(job: Job) -> dict:
    """Run one mission to its end and return its row (:func:`sitl.campaign.rows.summary_row`).
    An incomplete folder of an earlier try is removed first."""
    d = Path(job.run_dir)
    if d.exists():
        shutil.rmtree(d)
    d.parent.mkdir(parents=True, exist_ok=True)
    Path(job.log_path).parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "sitl.cli", *job.args]
    if job.nice:
        cmd = ["nice", "-n", str(job.nice), *cmd]
    t0 = time.monotonic()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    rc, timed_out, interrupted = None, False, False
    if not _stopping.is_set():
        with open(job.log_path, "w") as logf:
            p = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
            with _live_lock:
                _live[p.pid] = p
            try:
                rc, timed_out = _finish(p, job.timeout_s)
            except KeyboardInterrupt:       # a Ray task cancelled: stop the mission cleanly, then report
                interrupted = True
                _signal_group(p, signal.SIGINT)
                rc, _ = _finish(p, KILL_AFTER_S)
            finally:
                with _live_lock:
                    _live.pop(p.pid, None)
    info = {"run_id": job.run.run_id, "command": cmd, "exit_code": rc, "wall_s": time.monotonic() - t0,
            "timed_out": timed_out, "interrupted": interrupted or rc is None, "host": socket.gethostname(),
            "started_utc": started, "seed": job.run.seed, "params": job.run.point.params}
    if d.is_dir():
        (d / CAMPAIGN_RUN_FILE).write_text(json.dumps(info, indent=1))
    return summary_row(job.run, read_summary(d), info, record_sha256(d), job.campaign)


def stop_all() -> None:
    """No new mission starts; every running one gets SIGINT (a clean stop that saves its records)."""
    _stopping.set()
    with _live_lock:
        procs = list(_live.values())
    for p in procs:
        _signal_group(p, signal.SIGINT)


def reset() -> None:
    _stopping.clear()


def local_pool(jobs: list[Job], workers: int) -> Iterator[dict]:
    """Rows in order of completion, ``workers`` missions at a time (threads waiting on processes).
    On KeyboardInterrupt: :func:`stop_all`, then the rows of the missions that still finish."""
    reset()
    with ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="mission") as ex:
        pending = {ex.submit(run_one, j) for j in jobs}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield f.result()
        finally:
            if pending:
                stop_all()
                for f in pending:
                    f.cancel()


def ray_available() -> bool:
    try:
        import ray  # noqa: F401  (third-party, optional extra)
    except ImportError:
        return False
    return True


def ray_pool(jobs: list[Job], address: str, workers: int) -> Iterator[dict]:
    """Rows in order of completion, each mission a Ray task (``num_cpus=1``) that writes its run folder
    to the campaign folder (shared storage on a cluster). ``address``: ``auto`` (a running cluster),
    ``local`` (start a local Ray with ``workers`` CPUs) or ``ray://HOST:PORT`` / ``HOST:PORT``."""
    try:
        import ray
    except ImportError:
        raise UsageError("--ray", "ray is not installed: pip install 'skyweave[cluster]'") from None
    env = {k: os.environ[k] for k in ("PYTHONPATH",) if k in os.environ}
    t0 = time.monotonic()
    kw = {"num_cpus": max(1, workers)} if address == "local" else {"address": address}
    for attempt in range(1, RAY_INIT_ATTEMPTS + 1):
        try:
            ray.init(**kw, runtime_env={"env_vars": env} if env else None, include_dashboard=False,
                     log_to_driver=False, logging_level=logging.WARNING)
            break
        except Exception as exc:        # noqa: BLE001  (ray raises a bare Exception when its node is slow to start)
            ray.shutdown()
            msg = " ".join(str(exc).split())[:200]
            if attempt == RAY_INIT_ATTEMPTS or address != "local":
                raise UsageError("--ray", f"cannot start or connect to {address!r}: {msg}") from None
            log.warning("ray.init(%s) attempt %d/%d failed (%s); retrying", address, attempt, RAY_INIT_ATTEMPTS, msg)
    log.info("ray.init(%s): %.1f s; cluster CPUs %s", address, time.monotonic() - t0,
             ray.cluster_resources().get("CPU"))
    task = ray.remote(num_cpus=1, max_retries=0)(run_one)
    refs = [task.remote(j) for j in jobs]
    try:
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            for r in done:
                yield ray.get(r)
    finally:
        for r in refs:
            ray.cancel(r)       # KeyboardInterrupt in the task: run_one stops its mission cleanly
        if refs:
            ray.wait(refs, num_returns=len(refs), timeout=KILL_AFTER_S + 30.0)      # bounded
        ray.shutdown()
