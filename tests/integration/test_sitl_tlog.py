"""A tlog written by the companion's link (companion.link.AutopilotLink) on a short SITL flight
works with pymavlink's ``mavflighttime.py`` and ``mavtogpx.py`` (the SITL streams
GLOBAL_POSITION_INT, GPS_RAW_INT with a 3D fix, VFR_HUD and SYS_STATUS).

Lockstep clock (deterministic, tlog time = simulated time); the flight: 40 s level, then
40 s of LOITER (turns), JSBSim.
"""

from __future__ import annotations

import logging
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion import frames

from companion.link import AutopilotLink
from sitl.clock import LockstepCoordinator
from sitl.client import SitlProcess
from sitl.mavlink_surface import MODE_LOITER, mavlink

pytestmark = pytest.mark.sitl

FLIGHT_S = 80.0
ORIGIN = (47.397742, 8.545594)  # the autopilot's default --origin
GRANT_STEPS = 12  # 0.1 s at 120 Hz


def _script(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    if not exe.exists():
        pytest.fail(f"{name} not installed next to {sys.executable} (pymavlink's tools)")
    return str(exe)


def _truth(tlog: Path) -> tuple[float, float, set[str]]:
    """(GPS flight time s, GLOBAL_POSITION_INT path length m, message types) of the tlog."""
    log = mavutil.mavlink_connection(str(tlog))
    first = last = None
    prev, dist, types = None, 0.0, set()
    while True:
        m = log.recv_match()
        if m is None:
            break
        types.add(m.get_type())
        if m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3:
            first = m._timestamp if first is None else first
            last = m._timestamp
        elif m.get_type() == "GLOBAL_POSITION_INT" and first is not None:
            p = frames.geodetic_to_enu(m.lat / 1e7, m.lon / 1e7, 0.0, ORIGIN[0], ORIGIN[1], 0.0)
            if prev is not None:
                dist += float(np.hypot(*(p[:2] - prev[:2])))
            prev = p
    return last - first, dist, types


def test_mavflighttime_and_mavtogpx_on_a_companion_tlog(tmp_path):
    tlog = tmp_path / "flight.tlog"
    proc = SitlProcess(clock="lockstep", extra_args=["--armed", "--position", "0", "0", "100"]).start()
    link = None
    try:
        link = AutopilotLink(f"udpout:127.0.0.1:{proc.port}", lockstep=LockstepCoordinator([("127.0.0.1", proc.lockstep_port)], timeout_s=20.0),
                             tlog=tlog, timeout_s=30.0)
        link.heartbeat()
        ack = None
        for _ in range(30):  # the autopilot may still be starting: it answers once it listens
            link.heartbeat()
            ack = link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000,
                               timeout_s=1.0, retries=1)
            if ack is not None:
                break
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, proc.log()
        steps = int(FLIGHT_S * 10)
        for k in range(steps):
            if k == steps // 2:
                ack = link.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   MODE_LOITER, timeout_s=1.0, retries=5)
                assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            link.grant(GRANT_STEPS)
    finally:
        if link is not None:
            link.close()
        proc.stop()
    t_true, d_true, types = _truth(tlog)
    for t in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS"):
        assert t in types, (t, types)
    out = subprocess.run([_script("mavflighttime.py"), str(tlog)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    mt = re.search(r"Total time in air: (\d+):(\d+)", out.stdout)
    md = re.search(r"Total distance travelled: ([\d.]+) meters", out.stdout)
    assert mt and md, out.stdout
    t_tool = 60 * int(mt.group(1)) + int(mt.group(2))
    d_tool = float(md.group(1))
    logging.getLogger(__name__).info("mavflighttime: %d s, %.1f m; tlog truth: %.2f s, %.1f m",
                                     t_tool, d_tool, t_true, d_true)
    # time: the tool works in whole seconds (2 s: truncation at both ends); the flight is FLIGHT_S long
    assert abs(t_tool - t_true) <= 2.0 and abs(t_true - FLIGHT_S) <= 1.0, (t_tool, t_true)
    # distance: GPS_RAW_INT at 5 Hz (chords) vs the 25 Hz GLOBAL_POSITION_INT path: within 1 %
    assert d_true > 0.8 * 25.0 * FLIGHT_S and abs(d_tool - d_true) <= 0.01 * d_true, (d_tool, d_true)
    gpx = subprocess.run([_script("mavtogpx.py"), str(tlog)], capture_output=True, text=True, timeout=60,
                         cwd=tmp_path)
    assert gpx.returncode == 0, gpx.stderr
    text = Path(str(tlog) + ".gpx").read_text()
    assert text.count("<trkpt") > 0.9 * FLIGHT_S * 25, text.count("<trkpt")  # GPS_RAW_INT + GLOBAL_POSITION_INT
