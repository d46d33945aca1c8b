"""Real ground stations against a real SITL process (JSBSim, UDP on 127.0.0.1).

MAVProxy (headless, commands on its stdin) connects, reports the mode, switches
to GUIDED and arms; MAVSDK-Python (native binding, no server) connects and reads
position and attitude telemetry. Every wait is bounded; processes are always killed.
"""

from __future__ import annotations

import math
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl.client import SitlProcess
from sitl.mavlink_surface import MODE_GUIDED

pytestmark = pytest.mark.sitl

START_ALT_M = 100.0


def _mavproxy_exe() -> str:
    exe = Path(sys.executable).with_name("mavproxy.py")
    if exe.exists():
        return str(exe)
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.fail("mavproxy.py not installed (pip install the 'test' extra)")
    return found


class _Lines:
    """Reads a process's stdout in a thread; ``wait_for`` a substring with a timeout."""

    def __init__(self, proc: subprocess.Popen):
        self.q: queue.Queue[str] = queue.Queue()
        self.lines: list[str] = []
        self.t = threading.Thread(target=self._pump, args=(proc.stdout,), daemon=True)
        self.t.start()

    def _pump(self, f):
        for raw in iter(f.readline, b""):
            self.q.put(raw.decode(errors="replace"))

    def wait_for(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        if any(text in ln for ln in self.lines):
            return True
        while time.monotonic() < deadline:
            try:
                ln = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(ln)
            if text in ln:
                return True
        return False


@pytest.fixture
def sitl_realtime(tmp_path):
    proc = SitlProcess(clock="realtime", extra_args=["--position", "0", "0", str(START_ALT_M)]).start()
    try:
        yield proc
    finally:
        proc.stop()


def test_mavproxy_connects_reports_mode_switches_to_guided_and_arms(sitl_realtime, tmp_path):
    cmd = [_mavproxy_exe(), f"--master=udpout:127.0.0.1:{sitl_realtime.port}", "--no-state",
           f"--state-basedir={tmp_path}"]
    mp = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          cwd=tmp_path, env=dict(os.environ, MAVLINK20="1"))
    try:
        out = _Lines(mp)
        # MAVProxy decodes the ArduPlane custom mode of our HEARTBEAT itself ("Mode FBWA")
        assert out.wait_for("Mode FBWA", 60), "".join(out.lines)
        assert out.wait_for("Received", 30), "parameter download did not finish:\n" + "".join(out.lines)
        mp.stdin.write(b"mode GUIDED\n")
        mp.stdin.flush()
        assert out.wait_for("DO_SET_MODE: ACCEPTED", 20), "".join(out.lines)
        assert out.wait_for("> Mode GUIDED", 20), "".join(out.lines)
        mp.stdin.write(b"arm throttle\n")
        mp.stdin.flush()
        assert out.wait_for("COMPONENT_ARM_DISARM: ACCEPTED", 20), "".join(out.lines)
        assert out.wait_for("ARMED", 20), "".join(out.lines)
        time.sleep(1.0)  # let the modules finish their start-up requests
        text = "".join(out.lines)
        for bad in ("Traceback", "timed out", "Exception", "Failed"):
            assert bad not in text, text
    finally:
        if mp.poll() is None:
            try:
                mp.stdin.write(b"exit\n")
                mp.stdin.flush()
                mp.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                mp.kill()
                mp.wait(5)
    sitl_realtime.stop()
    st = sitl_realtime.stats()
    assert st["mode"] == MODE_GUIDED and st["armed"] is True
    c = st["counters"]
    assert c["handler_ex"] == 0 and c["bad_frames"] == 0 and c["rx_msgs"] > 5
    assert st["unsupported_commands"] == {}, st["unsupported_commands"]


def test_mavsdk_connects_and_reads_position_and_attitude(sitl_realtime):
    from mavsdk import ComponentType, Configuration, LogLevel, Mavsdk, log_subscribe, log_unsubscribe
    from mavsdk.plugins.telemetry import Telemetry

    problems: list[str] = []

    def on_log(level, message, file, line):  # MAVSDK's own warnings/errors about what it received
        if level >= LogLevel.WARN:
            problems.append(f"{level.name}: {message} ({file}:{line})")
        return True

    log_subscribe(on_log)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(sdk.add_any_connection(f"udpout://127.0.0.1:{sitl_realtime.port}")) == 0
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        tel = Telemetry(system)
        got: dict[str, list] = {"pos": [], "att": []}
        tel.subscribe_position(lambda p, _ud: got["pos"].append(p))
        tel.subscribe_attitude_euler(lambda a, _ud: got["att"].append(a))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (len(got["pos"]) < 10 or len(got["att"]) < 10):
            time.sleep(0.05)
        assert len(got["pos"]) >= 10 and len(got["att"]) >= 10, {k: len(v) for k, v in got.items()}
        pos, att = got["pos"][-1], got["att"][-1]
        # trimmed level flight at 25 m/s north from (0, 0, 100 m) about the default origin
        assert abs(pos.latitude_deg - 47.397742) < 0.01 and abs(pos.longitude_deg - 8.545594) < 0.01
        assert abs(pos.relative_altitude_m - START_ALT_M) < 10.0
        assert abs(att.roll_deg) < 10.0 and abs(att.pitch_deg) < 15.0
        # the position moves (telemetry is live, not a constant)
        lats = [p.latitude_deg for p in got["pos"]]
        assert max(lats) - min(lats) > 0.0
        assert math.isfinite(att.yaw_deg)
        # the parameter protocol and arming through MAVSDK's own plugins
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.param import Param

        param = Param(system)
        assert param.get_param_float("GUID_TIMEOUT") == pytest.approx(3.0)
        param.set_param_float("GUID_TIMEOUT", 2.5)
        assert param.get_param_float("GUID_TIMEOUT") == pytest.approx(2.5)
        Action(system).arm()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not tel.armed():
            time.sleep(0.1)
        assert tel.armed()
        assert problems == [], problems
    finally:
        sdk.destroy()
        log_unsubscribe()
    sitl_realtime.stop()
    st = sitl_realtime.stats()
    assert st["counters"]["handler_ex"] == 0 and st["counters"]["bad_frames"] == 0
    assert st["unsupported_commands"] == {}, st["unsupported_commands"]
