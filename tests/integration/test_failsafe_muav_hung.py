"""Issue 13 item 2, row 3: the MUAV process hung (SIGSTOP) in a realtime mission with no ``[links]``
table. Before: nothing happened (the UAVs held GUIDED at their velocity; ``ok``). Now every
companion raises ``muav-lost`` within ``failsafe.muav_timeout_s`` (+ one cycle) of the last VFT it
got, flies the held VFTs (GUIDED, setpoints still sent, no mode request while the hold lasts),
and after SIGCONT the MUAV catches up with the launcher's TICK and every companion reports
``muav-restored``; the mission ends ``degraded`` (exit 6) with the failsafes counted.

3 UAVs, kinematic stand-in vehicle, realtime, 36 s of mission; the MUAV stopped for 8 s
(< ``vft_hold_s`` = 15 s: no LOITER)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.failsafe import FailsafeSpec
from sitl.mission.mesh_record import load_run

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]
CHUNK = 5
DT_S = 0.5
STOP_S = 8.0
FS = FailsafeSpec()


def _pid_of(launcher_pid: int, module: str) -> int | None:
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"--parent-pid {launcher_pid} " in cmd + " " and f"-m {module} " in cmd:
            return int(p.name)
    return None


def test_muav_sigstop_raises_muav_lost_everywhere_and_recovers(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, JSBSIM_DEBUG="0", MAVLINK20="1", PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "sitl.mission.launcher", "run", "fixedwing", "--out", str(out),
                             "--quiet", "--no-plots", "--model", "kinematic", "--uavs", "3", "--allow-unobservable",
                             "--clock", "realtime", "--duration", "36", "--record-chunk", str(CHUNK)],
                            cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 240.0
        while len(list(out.glob("muav.part*.npz"))) * CHUNK < 16:        # 8 s of mission flown
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < end, "the MUAV did not reach 8 s of mission"
            time.sleep(0.1)
        muav = _pid_of(proc.pid, "companion.muav")
        assert muav is not None
        os.kill(muav, signal.SIGSTOP)
        time.sleep(STOP_S)
        os.kill(muav, signal.SIGCONT)
        o, e = proc.communicate(timeout=240.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    s = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 6 and s["status"] == "degraded", (s["status"], e[-3000:])
    # every companion at least once (a realtime MUAV on a loaded host may fall out of step again)
    assert s["failsafes"].get("muav-lost", 0) >= 3, s["failsafes"]
    assert any("failsafes fired" in w and "no fault injected" in w for w in s["warnings"]), s["warnings"]
    assert "mission: failsafes fired" in e
    run = load_run(out)
    ev = run.events
    meta = json.loads((out / "muav.json").read_text())
    print({u: [(x["kind"], round(x["time_s"], 2)) for x in ev if x.get("uav_id") == u and x["kind"].startswith("muav")]
           for u in (1, 2, 3)}, meta["mesh"]["catch_up"], s["warnings"])
    for u in (1, 2, 3):
        lost = [x for x in ev if x["kind"] == "muav-lost" and x["uav_id"] == u]
        back = [x for x in ev if x["kind"] == "muav-restored" and x["uav_id"] == u]
        assert lost and len(back) == len(lost), (u, lost, back)
        for x in lost:
            # declared within the timeout of the last VFT the companion received, in its first cycle
            # after it (+ one cycle: a realtime companion on a loaded host may run a cycle late)
            age = x["time_s"] - x["last_vft_s"]
            assert FS.muav_timeout_s < age <= FS.muav_timeout_s + 2 * DT_S + 1e-6, (u, age)
        # the SIGSTOP episode: the longest; lost for about the stop (8 s; realtime: +-3 s), no loiter
        j = max(range(len(back)), key=lambda i: back[i]["lost_s"])
        assert back[j]["loitered"] is False, (u, back[j])
        assert STOP_S - 3.0 <= back[j]["lost_s"] + FS.muav_timeout_s <= STOP_S + 3.0, (u, back[j])
        # no mode request while it held the VFTs: it kept flying GUIDED on them
        t0, t1 = lost[j]["time_s"], back[j]["time_s"]
        assert not [x for x in ev if x["kind"] in ("mode-request", "vft-hold-expired") and x.get("uav_id") == u
                    and t0 <= x["time_s"] <= t1], u
    i0 = np.searchsorted(run["time_s"], min(x["time_s"] for x in ev if x["kind"] == "muav-lost"))
    i1 = np.searchsorted(run["time_s"], max(x["time_s"] for x in ev if x["kind"] == "muav-restored"))
    cmds = run["v_cmd_enu_mps"][i0:i1]
    assert len(cmds) and np.isfinite(cmds).all()
    assert meta["mesh"]["catch_up"]["catch_ups"] >= 1, meta["mesh"]["catch_up"]
