"""The launcher stops cleanly: Ctrl-C (SIGINT) or the failure of a core process (the world)
ends every child, leaves no orphan, and still writes the run folder."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


def _ours(launcher_pid: int, out: Path) -> list[int]:
    """pids whose command line names the launcher as parent or the run folder."""
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == launcher_pid:
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"--parent-pid {launcher_pid}" in cmd or str(out) in cmd:
            found.append(int(p.name))
    return found


def _start(out: Path):
    env = dict(os.environ, JSBSIM_DEBUG="0", MAVLINK20="1")
    return subprocess.Popen([sys.executable, "-m", "sitl.mission.launcher", "run", "fixedwing", "--out",
                             str(out), "--quiet", "--no-plots", "--duration", "400"], cwd=str(REPO), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _wait_flying(proc, out: Path, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stdout.read().decode()[-2000:]
        logs = list((out / "logs").glob("sitl*.log")) if (out / "logs").exists() else []
        if len(logs) == 5 and len(_ours(proc.pid, out)) >= 12:
            time.sleep(3.0)
            return
        time.sleep(0.2)
    raise AssertionError("mission did not start")


@pytest.mark.parametrize("how", ["sigint", "world-dies"])
def test_stop_leaves_no_orphans(tmp_path, how):
    out = tmp_path / how
    proc = _start(out)
    try:
        _wait_flying(proc, out)
        if how == "sigint":
            proc.send_signal(signal.SIGINT)
        else:
            world = [p for p in _ours(proc.pid, out)
                     if b"sitl.world" in Path(f"/proc/{p}/cmdline").read_bytes()]
            assert len(world) == 1
            os.kill(world[0], signal.SIGKILL)
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == (130 if how == "sigint" else 1)      # docs/mission.md: 130 interrupted, 1 failed
    end = time.monotonic() + 10.0
    while _ours(proc.pid, out) and time.monotonic() < end:
        time.sleep(0.1)
    assert _ours(proc.pid, out) == []
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == ("interrupted" if how == "sigint" else s["status"])
    if how == "world-dies":
        assert s["status"].startswith("failed: world exited")
