"""Issue 12 item 4 end to end: ``companion_proc --profile hardware`` next to an autopilot FRONTED BY
MAVProxy, as on a real aircraft (the flight controller's link goes to MAVProxy, which serves the
companion and the ground station).

* The SITL autopilot (realtime, kinematic model) flies armed in FBWA at 100 m, at the scenario's
  start, about the scenario's geodetic origin; MAVProxy (``--non-interactive``, ``--streamrate=-1``:
  it leaves the stream rates alone) is its only master link and outputs to the companion's UDP port.
* The mission's router and clock are the launcher in ``--attach`` mode (1 UAV, realtime); the world
  and the MUAV are started by hand, the companion with ``--profile hardware`` and no ``--clock``.
* The companion prints its start-up checks (autopilot found, mode, armed, GPS fix, EKF origin,
  stream rates), stays in standby (no setpoint, no mode request: engage by command is the hardware
  default) until a second pymavlink client (the ground station, on the autopilot's own port; the
  autopilot routes component 191's commands to its other links) sends MAV_CMD_USER_1; then it
  requests GUIDED itself and flies: setpoints received by the autopilot, which is in GUIDED.

Unsigned (``--no-signing``): the GCS here has no key; docs/security.md says how a MAVProxy user
gets the run folder's key (``signing setup``). Every wait is bounded; every process is stopped.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.scenario import prepare_scenario
from sitl.client import SitlProcess
from sitl.mavlink_surface import MODE_GUIDED
from tests.integration.test_sitl_gcs import _mavproxy_exe

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 90.0           # the test stops the mission once it has seen the companion fly
CHECKS = ("autopilot_found = True", "mode = FBWA", "armed = True", "gps_fix_type = 3", "ekf_origin = ",
          "stream_method = ")


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(cond, timeout_s: float, every_s: float = 0.2) -> bool:
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(every_s)
    return bool(cond())


def test_hardware_profile_behind_mavproxy_checks_engages_by_command_and_flies(tmp_path):
    out, mission, port = tmp_path / "run", f"hw{os.getpid()}", _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MAVLINK20": "1"}
    scn = prepare_scenario(Namespace(scenario="fixedwing", seed=None, duration=DURATION_S, uavs=1, dt=None))
    u = scn.uavs[0]
    o = scn.origin
    heading = math.degrees(math.atan2(u.start_vel_enu_mps[0], u.start_vel_enu_mps[1])) % 360.0
    common = ["--scenario", "fixedwing", "--uavs", "1", "--duration", str(DURATION_S), "--mission", mission,
              "--connect", ep, "--run-dir", str(out), "--parent-pid", str(os.getpid())]
    procs: list[subprocess.Popen] = []
    sitl = gcs = None
    logs = {}

    def start(name, cmd, **kw):
        logs[name] = tmp_path / f"{name}.log"
        p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=open(logs[name], "wb"), stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True, **kw)
        procs.append(p)
        return p

    try:
        launcher = start("launcher", [sys.executable, "-m", "sitl.mission.launcher", "run", "fixedwing", "--uavs", "1",
                                      "--duration", str(DURATION_S), "--attach", "--mission", mission, "--listen", ep,
                                      "--out", str(out), "--quiet", "--no-signing", "--no-secure", "--clock",
                                      "realtime", "--allow-unobservable"])
        assert _until(lambda: (out / "logs").exists(), 90.0), logs["launcher"].read_text()[-2000:]
        time.sleep(1.0)
        start("world", [sys.executable, "-m", "sitl.world", *common, "--clock", "realtime"])
        start("muav", [sys.executable, "-m", "companion.muav", *common, "--clock", "realtime"])
        sitl = SitlProcess(clock="realtime", model="kinematic", extra_args=[
            "--armed", "--mode", "FBWA", "--position", *map(str, u.start_enu_m), "--heading-deg", f"{heading:.3f}",
            "--origin", f"{o.lat_deg:.9f},{o.lon_deg:.9f},{o.alt_m:.3f}"]).start()
        comp_port = _free_port(socket.SOCK_DGRAM)
        start("mavproxy", [_mavproxy_exe(), f"--master=udpout:127.0.0.1:{sitl.port}",
                           f"--out=udp:127.0.0.1:{comp_port}", "--non-interactive", "--streamrate=-1", "--no-state",
                           f"--state-basedir={tmp_path}"])
        start("companion", [sys.executable, "-m", "companion.companion_proc", "--uav-id", "1", "--mavlink",
                            f"udpin:127.0.0.1:{comp_port}", "--target-system", "1", "--profile", "hardware",
                            *common])
        clog = lambda: logs["companion"].read_text(errors="replace")  # noqa: E731
        assert _until(lambda: all(c in clog() for c in CHECKS), 120.0), clog()[-3000:]
        # standby: the mission runs (ticks), the companion commands nothing
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.port}", source_system=255, source_component=190)
        status = {"c": None, "ap_mode": None}

        def pump(seconds: float) -> None:
            end = time.monotonic() + seconds
            hb = 0.0
            while time.monotonic() < end:
                if time.monotonic() >= hb:
                    hb = time.monotonic() + 0.5
                    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
                if m is not None and m.get_srcComponent() == 191:
                    status["c"] = m.system_status
                elif m is not None and m.get_srcComponent() == 1:
                    status["ap_mode"] = m.custom_mode

        assert _until(lambda: (pump(0.5), status["c"] == mavlink.MAV_STATE_STANDBY)[1], 90.0, 0.0), clog()[-2000:]
        pump(3.0)
        assert status["c"] == mavlink.MAV_STATE_STANDBY          # not engaged on its own
        t_engage = time.monotonic()
        # engage by command, re-sent while the companion is not ACTIVE with the autopilot in GUIDED
        # (UDP through two hops; on an overloaded machine the first engage can time out waiting for
        # GUIDED, authority "did not enter GUIDED within 5 s", and is released: bounded, 120 s)
        flying = lambda: status["c"] == mavlink.MAV_STATE_ACTIVE and status["ap_mode"] == MODE_GUIDED  # noqa: E731
        end = time.monotonic() + 120.0
        while not flying() and time.monotonic() < end:
            if status["c"] != mavlink.MAV_STATE_ACTIVE:
                gcs.mav.command_long_send(1, 191, mavlink.MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0)
            pump(2.0)
        assert flying(), (status, clog()[-3000:])
        log.info("engaged and in GUIDED %.1f s after the first MAV_CMD_USER_1", time.monotonic() - t_engage)
        pump(8.0)                   # it flies: the autopilot in GUIDED (requested by the companion)
        mode_flying = status["ap_mode"]
        launcher.send_signal(signal.SIGINT)
        launcher.wait(timeout=120)
    finally:
        if gcs is not None:
            gcs.close()
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        if sitl is not None:
            sitl.stop()
    text = clog()
    assert "Traceback" not in text, text[-3000:]
    st = sitl.stats()
    log.info("autopilot: mode %s, setpoints %d, mode requests %s", st["mode"], st["counters"]["setpoints"],
             st["mode_requests"])
    # (after the mission the setpoints stop and the autopilot's guided timeout loiters: its final mode
    # is not the flying one, so the mode is the one its HEARTBEAT reported while the companion flew)
    assert mode_flying == MODE_GUIDED and st["armed"]
    assert st["counters"]["setpoints"] >= 10
    assert [who for _, who in st["mode_requests"]] and {who for _, who in st["mode_requests"]} == {"1/191"}
    rec = json.loads((out / "uav1.json").read_text())
    chk = [e for e in rec["events"] if e["kind"] == "startup-checks"][0]
    assert chk["profile"] == "hardware" and chk["engage"] == "command" and chk["autopilot_found"]
    assert chk["mode"] == "FBWA" and chk["armed"] and chk["gps_fix_type"] >= 3 and chk["ekf_origin"] is not None
    auth = [e for e in rec["events"] if e["kind"] == "authority"]
    assert auth and auth[0]["to"] == "engaged" and "command" in auth[0]["cause"].lower(), auth
    assert all(e["to"] != "engaged" or "command" in e["cause"].lower() for e in auth), auth
    rows = np.load(out / "uav1.npz")
    t_eng = auth[0]["time_s"]
    assert not rows["setpoint_sent"][rows["time_s"] < t_eng - 1e-9].any()      # standby: nothing sent
    assert rows["setpoint_sent"].sum() >= 8


def test_mavproxy_signs_with_the_run_folders_passphrase_and_commands_a_signed_autopilot(tmp_path):
    """docs/security.md, "A ground station on a signed mission": MAVProxy's ``signing key
    <uav0.passphrase>`` is the key of ``uav0.key`` (the autopilot's): its mode change is accepted,
    signed (the autopilot's counters: signed frames accepted, none with a bad signature). That an
    unsigned one is rejected is tests/integration/test_sitl_signing.py."""
    from companion.signing import passphrase_path, write_keys
    from tests.integration.test_sitl_gcs import _Lines

    key_file = write_keys(tmp_path / "keys", 1)[0]
    phrase = passphrase_path(tmp_path / "keys", 0).read_text().strip()
    sitl = SitlProcess(clock="realtime", model="kinematic", extra_args=[
        "--armed", "--mode", "FBWA", "--position", "0", "0", "100", "--signing-key", str(key_file)]).start()
    mp = subprocess.Popen([_mavproxy_exe(), f"--master=udpout:127.0.0.1:{sitl.port}", "--no-state",
                           f"--state-basedir={tmp_path}"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, cwd=tmp_path, env=dict(os.environ, MAVLINK20="1"))

    def send(line: str) -> None:
        mp.stdin.write(line.encode() + b"\n")
        mp.stdin.flush()

    try:
        out = _Lines(mp)
        send(f"signing key {phrase}")             # what docs/security.md tells a MAVProxy user to type
        assert out.wait_for("Setup signing key", 180), "".join(out.lines)
        assert out.wait_for("Mode FBWA", 180), "".join(out.lines)
        send("mode GUIDED")
        assert out.wait_for("Mode GUIDED", 60), "".join(out.lines)
    finally:
        if mp.poll() is None:
            mp.kill()
            mp.wait(10)
        sitl.stop()
    st = sitl.stats()
    assert st["mode"] == MODE_GUIDED
    assert st["counters"]["sig_ok"] >= 1 and st["counters"]["sig_bad"] == 0
