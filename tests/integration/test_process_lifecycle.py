"""Processes that always end and records that survive a SIGKILL, on real processes (no mission):
companion.lifecycle (issue 13 item 4) and companion.recorder (item 8)."""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from companion import recorder as R

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


def _py(code: str, timeout: float = 60.0):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=str(REPO), capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ, PYTHONPATH=str(REPO)))


def test_start_up_exception_with_a_live_thread_still_exits():
    """A non-daemon thread (as a zenoh session leaves) cannot keep a failed process alive."""
    r = _py("""
        import threading, time
        from companion.lifecycle import run_guarded, hard_exit, register_cleanup
        threading.Thread(target=time.sleep, args=(600,)).start()
        register_cleanup(lambda: print("cleanup ran", flush=True))
        def body():
            raise ValueError("--uav-id 70000 outside [1, 65535]")
        hard_exit(run_guarded("companion 70000", body))
    """)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == ["error: companion 70000: ValueError: --uav-id 70000 outside [1, 65535]"]
    assert "cleanup ran" in r.stdout


def test_sigterm_in_start_up_ends_at_once_and_in_loop_after_the_save():
    r = _py("""
        import os, signal, threading, time
        from companion.lifecycle import StopSignals, StopRequested
        stop = threading.Event()
        s = StopSignals(stop.set, grace_s=0.5)
        try:                                  # start-up: a blocking wait is ended by the signal
            threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
            threading.Event().wait(30)
            print("not interrupted")
        except StopRequested as e:
            print("startup stop", e.signum)
        s.signum = None
        stop.clear()
        s.running = True                      # loop: blocked in a call that never returns by itself
        t0 = time.monotonic()
        try:
            threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
            time.sleep(30)
        except StopRequested:
            s.saving = True
            print("loop interrupted after grace", stop.is_set(), round(time.monotonic() - t0) < 10)
        print("exit", s.exit_status(0))
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["startup stop 15", "loop interrupted after grace True True", "exit 143"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux")
def test_pdeathsig_child_gets_sigterm_when_its_parent_is_killed(tmp_path):
    """A parent SIGKILLed: its child (pdeathsig) gets SIGTERM and runs its handler."""
    flag = tmp_path / "got_sigterm"
    child = textwrap.dedent(f"""
        import os, signal, sys, time
        from companion.lifecycle import die_with_parent
        signal.signal(signal.SIGTERM, lambda *a: (open({str(flag)!r}, "w").write("x"), os._exit(0)))
        die_with_parent(int(sys.argv[1]))
        print(os.getpid(), flush=True)
        time.sleep(60)
    """)
    parent = textwrap.dedent(f"""
        import os, subprocess, sys, time
        p = subprocess.Popen([sys.executable, "-c", {child!r}, str(os.getpid())], stdout=subprocess.PIPE, text=True)
        print(p.stdout.readline().strip(), flush=True)
        time.sleep(60)
    """)
    par = subprocess.Popen([sys.executable, "-c", parent], cwd=str(REPO), stdout=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        cpid = int(par.stdout.readline())
        os.kill(par.pid, signal.SIGKILL)
        par.wait(10)
        for _ in range(100):
            if flag.exists():
                break
            subprocess.run(["sleep", "0.1"])
        assert flag.exists()

        def gone() -> bool:
            try:
                return Path(f"/proc/{cpid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
            except OSError:
                return True
        for _ in range(100):                # the handler wrote the flag; its os._exit follows
            if gone():
                break
            subprocess.run(["sleep", "0.1"])
        assert gone()
    finally:
        if par.poll() is None:
            par.kill()


def test_sigkill_between_chunks_leaves_only_whole_chunks(tmp_path):
    """A real SIGKILL of a writing process: every chunk on disk loads, and holds the rows before the kill."""
    code = (
        "import os, signal, numpy as np, sys\n"
        "from companion.recorder import ChunkedRecord\n"
        f"rec = ChunkedRecord({str(tmp_path)!r}, 'uav1', chunk_rows=10)\n"
        "rows = {'time_s': [], 'x': []}\n"
        "for k in range(1000):\n"
        "    rows['time_s'].append(k * 0.5); rows['x'].append(np.arange(50.0) + k)\n"
        "    rec.flush(rows)\n"
        "    if k == 234: os.kill(os.getpid(), signal.SIGKILL)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == -9
    part = R.load_part(tmp_path, "uav1")
    assert part.state == R.PARTIAL
    assert part.rows == 230                 # 235 rows appended, the last whole chunk ends at 230
    np.testing.assert_array_equal(part.arrays["x"][:, 0], np.arange(230.0))
    assert not list(tmp_path.glob(".*.tmp"))
