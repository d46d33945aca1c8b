"""Every stop saves every record (issue 11 item 4; issue 13 items 4, 8, rows 4, 10, 11).

Short lockstep missions (kinematic stand-in vehicle, 2-3 UAVs, 40 s of mission at dt = 0.5 s,
records in chunks of 5 cycles): SIGINT of the launcher at ~50 %, SIGKILL of one SITL, one
companion and the world at ~50 %, SIGKILL of the launcher itself, a child failing at start-up,
and an existing ``--out``."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.recorder import load_part
from sitl.mission.mesh_record import load_run

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]
CHUNK = 5
DT_S = 0.5          # the fixedwing scenario's guidance period


def _launch(out: Path, *extra: str, uavs: int = 2, duration: float = 40.0) -> subprocess.Popen:
    env = dict(os.environ, JSBSIM_DEBUG="0", MAVLINK20="1", PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "sitl.mission.launcher", "run", "fixedwing", "--out", str(out),
                             "--quiet", "--no-plots", "--model", "kinematic", "--uavs", str(uavs), "--allow-unobservable", "--duration",
                             str(duration), "--record-chunk", str(CHUNK), *extra], cwd=str(REPO), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _children(launcher_pid: int) -> list[int]:
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (p / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if f"--parent-pid {launcher_pid} " in cmd + " " and state != "Z":
            found.append(int(p.name))
    return found


def _wait_world_rows(proc, out: Path, rows: int, timeout_s: float = 240.0) -> None:
    """Until the world has written chunks covering ``rows`` cycles."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        if len(list(out.glob("world.part*.npz"))) * CHUNK >= rows:
            return
        time.sleep(0.2)
    raise AssertionError(f"the world did not reach {rows} cycles")


def _finish(proc, timeout_s: float = 120.0) -> tuple[int, str, str]:
    try:
        o, e = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, o, e


def test_sigint_at_half_leaves_a_complete_loadable_run(tmp_path):
    out = tmp_path / "run"
    proc = _launch(out)
    _wait_world_rows(proc, out, 40)         # 40 of 80 cycles
    proc.send_signal(signal.SIGINT)
    rc, o, e = _finish(proc)
    assert rc == 130, e[-3000:]             # interrupted (sitl.mission.status exit codes)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted"
    assert s["parts"] == {"world": "complete", "muav": "complete", "uav1": "complete", "uav2": "complete"}
    assert s["partial"] is False and s["stop"]["killed"] == []
    run = load_run(out)
    T = len(run["time_s"])
    assert 40 <= T < 80
    assert np.isfinite(run["uav_pos_enu_m"]).all() and np.isfinite(run["v_cmd_enu_mps"][: T - 1]).all()
    assert all(s["part_rows"][n] >= T - 1 for n in s["part_rows"])
    assert (out / "uav1.tlog").stat().st_size > 0 and not list(out.glob("*.part*.npz"))


def test_sigkill_of_a_sitl_a_companion_and_the_world_at_half(tmp_path):
    out = tmp_path / "run"
    proc = _launch(out, "--kill", "sitl1@20", "--kill", "companion2@20", "--kill", "world@24", uavs=3)
    rc, o, e = _finish(proc, 400.0)
    assert rc == 1, e[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed: world exited with -9 in flight: killed by SIGKILL", s["status"]
    kills = {k["name"]: k["cycle"] for k in json.loads((out / "mission.json").read_text())["info"]["kills"]}
    assert kills == {"sitl1": 40, "companion2": 40, "world": 48}
    # every other part complete; each killed part keeps everything up to its last chunk before the kill
    assert s["parts"] == {"world": "partial", "muav": "complete", "uav1": "partial", "uav2": "partial",
                          "uav3": "complete"}
    assert s["partial"] is True
    for name, k in (("uav1", kills["sitl1"]), ("uav2", kills["companion2"]), ("world", kills["world"])):
        part = load_part(out, name)
        boundary = (k // CHUNK) * CHUNK
        assert part.rows >= boundary, (name, part.rows, boundary)
        np.testing.assert_allclose(part.arrays["time_s"], DT_S * np.arange(part.rows))
    assert load_part(out, "uav3").rows >= kills["world"]
    run = load_run(out)
    assert len(run["time_s"]) == load_part(out, "world").rows
    assert np.isfinite(run["v_cmd_enu_mps"][:40, :2]).all()     # the killed UAVs' commands before the kill


def test_launcher_killed_leaves_no_orphan_and_the_run_merges(tmp_path):
    out = tmp_path / "run"
    proc = _launch(out)
    _wait_world_rows(proc, out, 40)
    kids = _children(proc.pid)
    assert len(kids) == 6                   # 2 SITL + 2 companions + world + MUAV
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    while _children(proc.pid) and time.monotonic() < t0 + 60.0:
        time.sleep(0.1)
    gone_s = time.monotonic() - t0
    assert _children(proc.pid) == [], f"orphans after {gone_s:.1f} s"
    print(f"children gone {gone_s:.2f} s after the launcher's SIGKILL")
    assert not (out / "summary.json").exists()
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "mission", "merge", str(out)], cwd=str(REPO),
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=120)
    assert r.returncode == 1, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"].startswith("failed: launcher died")
    # the children saved on the SIGTERM of PR_SET_PDEATHSIG: every part complete
    assert s["parts"] == {"world": "complete", "muav": "complete", "uav1": "complete", "uav2": "complete"}
    assert s["cycles"] >= 40 and load_run(out)["uav_pos_enu_m"].shape == (s["cycles"], 2, 3)


def test_child_failing_at_start_up_is_reported_with_its_reason(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "uav1.tlog").mkdir()             # companion 1 cannot open its tlog
    t0 = time.time()
    proc = _launch(out, "--overwrite")
    rc, o, e = _finish(proc, 180.0)
    wall = time.time() - t0
    assert rc == 1, e[-3000:]
    s = json.loads((out / "summary.json").read_text())
    fc = s["failed_child"]
    assert fc["name"] == "companion1" and fc["returncode"] == 1 and fc["when"] == "at start-up"
    assert fc["reason"].startswith("error: companion 1: IsADirectoryError:") and "uav1.tlog" in fc["reason"]
    assert s["status"] == f"failed: companion1 exited with 1 at start-up: {fc['reason']}"
    log = (out / "logs" / "companion1.log").read_text()
    assert "Traceback" not in log
    print(f"launcher wall {wall:.1f} s, failure detected {fc['detect_latency_s']:.2f} s after the child's last output")
    assert s["parts"]["uav1"] == "missing" and s["stop"]["killed"] == []


def test_existing_out_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    proc = _launch(out)
    rc, o, e = _finish(proc, 120.0)
    assert rc == 2
    assert e.strip().splitlines()[-1].startswith(f"error: --out: {out} is not empty")
    assert (out / "summary.json").read_text() == "{}" and sorted(p.name for p in out.iterdir()) == ["summary.json"]


def _tlog_whole_frames(p: Path) -> int:
    """Frames of a .tlog (8-byte stamp + MAVLink 2 frame); fails on a cut frame."""
    b, i, n = p.read_bytes(), 0, 0
    while i < len(b):
        assert i + 8 + 10 <= len(b) and b[i + 8] in (0xFD, 0xFE), f"{p.name}: bad frame at byte {i}"
        if b[i + 8] == 0xFD:
            size = 12 + b[i + 9] + (13 if b[i + 10] & 1 else 0)
        else:
            size = 8 + b[i + 9]
        i += 8 + size
        n += 1
    assert i == len(b), f"{p.name}: cut frame at the end"
    return n


def test_full_disk_fails_the_mission_with_a_valid_summary_and_no_half_file(tmp_path):
    """Row 6: the run folder on a small tmpfs (root only) fills in flight."""
    fs = tmp_path / "fs"
    fs.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=384k", "tmpfs", str(fs)],
                                           capture_output=True).returncode != 0:
        pytest.skip("needs root to mount a small tmpfs")
    try:
        out = fs / "run"
        proc = _launch(out)
        rc, o, e = _finish(proc, 300.0)
        assert rc == 1, e[-3000:]
        s = json.loads((out / "summary.json").read_text())
        print("status:", s["status"])
        assert s["status"].startswith("failed: ")
        assert "disk full" in s["status"] or "file system is full" in s["status"], s["status"]
        npz = list(out.glob("*.npz"))
        for p in npz:
            assert p.stat().st_size > 0, p
            with np.load(p) as z:
                [z[k] for k in z.files]
        for p in out.glob("*.tlog"):
            _tlog_whole_frames(p)
        assert not list(out.glob(".*.tmp")) and not (out / ".reserve").exists()
    finally:
        subprocess.run(["umount", "-l", str(fs)], capture_output=True)
