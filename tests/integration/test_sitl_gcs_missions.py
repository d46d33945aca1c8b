"""MAVProxy (headless) flies the SITL autopilot (JSBSim) with ``guided LAT LON ALT`` and a
``wp load`` of a 4-point mission in AUTO, as an ArduPilot-SITL user would.

A pymavlink observer (its own link, so its stream rates are its own) records the flown
path from GLOBAL_POSITION_INT and the MISSION_ITEM_REACHED messages. Realtime clock at
``--speed 4``; every wait is bounded; processes are always stopped.
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import time

import numpy as np
import pytest
from pymavlink import mavutil

from companion import frames
from sitl.client import SitlProcess
from sitl.mavlink_surface import MODE_RTL
from tests.integration.test_sitl_gcs import _Lines, _mavproxy_exe

pytestmark = pytest.mark.sitl
log = logging.getLogger(__name__)

ORIGIN = (47.397742, 8.545594, 0.0)
SPEED = 4.0
WP_RADIUS_M = 90.0      # the autopilot's WP_RADIUS default
LOITER_RADIUS_M = 80.0  # WP_LOITER_RAD default
#: the guided point (ENU m about the origin; altitude above home)
GUIDED_ENU = (600.0, 500.0, 130.0)
#: the mission's four waypoints (ENU m, altitude above home)
MISSION_ENU = [(600.0, -200.0, 110.0), (0.0, -500.0, 100.0), (-500.0, 0.0, 120.0), (0.0, 400.0, 100.0)]


def _geo(p):
    lat, lon, _ = frames.enu_to_geodetic(np.array([p[0], p[1], 0.0]), *ORIGIN)
    return lat, lon


class _Observer:
    """A pymavlink client on its own link: position (ENU m), MISSION_ITEM_REACHED seqs."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250,
                                               source_component=190, dialect="ardupilotmega")
        self.enu: list[tuple[float, float, float, float]] = []  # t_s, e, n, u
        self.reached: list[int] = []
        self.texts: list[str] = []
        self.mode: int | None = None
        self._last_hb = 0.0

    def poll(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() - self._last_hb > 1.0:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                self._last_hb = time.monotonic()
            m = self.conn.recv_match(type=["GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED", "HEARTBEAT", "STATUSTEXT"],
                                     blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "GLOBAL_POSITION_INT":
                p = frames.geodetic_to_enu(m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, *ORIGIN)
                self.enu.append((m.time_boot_ms / 1000.0, float(p[0]), float(p[1]), float(p[2])))
            elif m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            elif m.get_type() == "MISSION_ITEM_REACHED":
                if not self.reached or self.reached[-1] != m.seq:
                    self.reached.append(int(m.seq))
            elif m.get_srcComponent() == 1:
                self.mode = int(m.custom_mode)

    def until(self, cond, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll(0.2)
            if cond():
                return True
        return False

    def closest(self, p, t_from_s: float = 0.0) -> float:
        return min((math.hypot(e - p[0], n - p[1]) for t, e, n, _ in self.enu if t >= t_from_s), default=math.inf)


def test_mavproxy_guided_and_wp_load_are_flown(tmp_path):
    proc = SitlProcess(clock="realtime", speed=SPEED,
                       extra_args=["--armed", "--position", "0", "0", "100", "--mode", "FBWA"]).start()
    obs = _Observer(proc.port)
    mp = subprocess.Popen([_mavproxy_exe(), f"--master=udpout:127.0.0.1:{proc.port}", "--no-state",
                           f"--state-basedir={tmp_path}"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, cwd=tmp_path, env=dict(os.environ, MAVLINK20="1"))

    def send(line: str) -> None:
        mp.stdin.write(line.encode() + b"\n")
        mp.stdin.flush()

    try:
        out = _Lines(mp)
        assert out.wait_for("Mode FBWA", 60), "".join(out.lines)
        assert out.wait_for("Received", 30), "".join(out.lines)
        # --- guided: accepted (DO_REPOSITION with CHANGE_MODE) and flown to the point
        lat, lon = _geo(GUIDED_ENU)
        send(f"guided {lat:.7f} {lon:.7f} {GUIDED_ENU[2]:.0f}")
        # accepted: the autopilot's STATUSTEXT (to every link) and, normally, MAVProxy's own ACK line
        # (MAVProxy's UDP socket can drop the one ACK datagram when the machine is overloaded)
        assert obs.until(lambda: "Guided target set" in obs.texts, 20.0), obs.texts
        if not out.wait_for("DO_REPOSITION: ACCEPTED", 10):
            log.warning("MAVProxy printed no DO_REPOSITION ACK (datagram lost?); the autopilot accepted it")
        assert obs.until(lambda: obs.enu and math.hypot(obs.enu[-1][1] - GUIDED_ENU[0],
                                                        obs.enu[-1][2] - GUIDED_ENU[1]) <= LOITER_RADIUS_M + 30.0,
                         90.0), obs.enu[-1:]
        obs.poll(40.0 / SPEED)  # 40 s of loiter: stays about the point, at the commanded height
        tail = [r for r in obs.enu if r[0] >= obs.enu[-1][0] - 20.0]
        r_max = max(math.hypot(e - GUIDED_ENU[0], n - GUIDED_ENU[1]) for _, e, n, _ in tail)
        alt_mean = float(np.mean([u for *_, u in tail]))
        log.info("guided: last 20 s max distance %.1f m from the point, mean height %.1f m (asked %.0f)",
                 r_max, alt_mean, GUIDED_ENU[2])
        assert r_max <= LOITER_RADIUS_M + 30.0
        assert abs(alt_mean - GUIDED_ENU[2]) <= 10.0
        # --- wp load of a 4-point mission (QGC WPL 110: home + 4 waypoints), then AUTO
        rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{ORIGIN[0]:.7f}\t{ORIGIN[1]:.7f}\t{ORIGIN[2]:.2f}\t1"]
        for i, p in enumerate(MISSION_ENU, start=1):
            la, lo = _geo(p)
            rows.append(f"{i}\t0\t3\t16\t0\t0\t0\t0\t{la:.7f}\t{lo:.7f}\t{p[2]:.2f}\t1")
        (tmp_path / "mission.txt").write_text("\n".join(rows) + "\n")
        send(f"wp load {tmp_path / 'mission.txt'}")
        assert out.wait_for("Sent all 5 waypoints", 30), "".join(out.lines)
        send("mode AUTO")
        assert out.wait_for("> Mode AUTO", 20) or out.wait_for("Mode AUTO", 5), "".join(out.lines)
        t_auto = obs.enu[-1][0]
        assert obs.until(lambda: obs.reached[-1:] == [4], 200.0), (obs.reached, obs.enu[-1:])
        assert obs.reached == [1, 2, 3, 4]
        log.info("AUTO: closest approach per waypoint %s m, mission flown in %.1f s (sim)",
                 [round(obs.closest(p, t_auto), 1) for p in MISSION_ENU], obs.enu[-1][0] - t_auto)
        for p in MISSION_ENU:  # each waypoint passed within the acceptance radius (+10 m margin)
            assert obs.closest(p, t_auto) <= WP_RADIUS_M + 10.0, (p, obs.closest(p, t_auto))
        assert obs.until(lambda: obs.mode == MODE_RTL, 20.0)  # mission end: RTL, as ArduPlane
        send("wp list")
        assert out.wait_for("Saved 5 waypoints", 20) or out.wait_for("Requesting 5 waypoints", 1), "".join(out.lines)
        text = "".join(out.lines)
        for bad in ("Traceback", "Exception"):
            assert bad not in text, text
    finally:
        if mp.poll() is None:
            try:
                send("exit")
                mp.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                mp.kill()
                mp.wait(5)
        obs.conn.close()
        proc.stop()
    st = proc.stats()
    assert st["unsupported_commands"] == {}, st["unsupported_commands"]
    assert st["counters"]["handler_ex"] == 0 and st["counters"]["mis_rej"] == 0
    assert [m for _, m, _ in st["mode_changes"]][:2] == ["GUIDED", "AUTO"], st["mode_changes"]
