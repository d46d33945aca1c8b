"""The SITL autopilot process with two independent pymavlink clients (stream rates per link)
and with ``--dialect px4`` (pre-stream requirement and loss timeout over UDP).

Realtime clock; rates are counted in simulated time (the messages' time_boot_ms), so the
machine's load does not change the counts. Every wait is bounded; processes always stop.
"""

from __future__ import annotations

import math
import os
import time

import pytest
from pymavlink import mavutil

from sitl.client import SitlProcess
from sitl.dialects import PX4_MAIN_OFFBOARD, px4_split
from sitl.mavlink_surface import mavlink, roll_pitch_yaw_to_quaternion

pytestmark = pytest.mark.sitl
os.environ.setdefault("MAVLINK20", "1")

WINDOW_S = 3.0


def _client(port: int, sysid: int):
    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190,
                                      dialect="ardupilotmega")


def _wait(conn, mtype, timeout_s, cond=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


def _hello(conn, timeout_s=60.0):
    """Heartbeats until the autopilot answers (it may not be listening yet)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        m = _wait(conn, "HEARTBEAT", 0.5)
        if m is not None:
            return m
    return None


def _ack(conn, command, timeout_s=10.0):
    return _wait(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == command)


def _attitude_times(conn, t_from_ms, t_to_ms, timeout_s):
    """time_boot_ms of the ATTITUDE messages in [t_from_ms, t_to_ms) (bounded by timeout_s)."""
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.time_boot_ms >= t_to_ms:
            return out
        if m.time_boot_ms >= t_from_ms:
            out.append(m.time_boot_ms)
    return out


def test_two_clients_get_their_own_rates():
    proc = SitlProcess(clock="realtime").start()
    a, b = _client(proc.port, 250), _client(proc.port, 251)
    try:
        assert _hello(a) is not None and _hello(b) is not None, proc.log()
        a.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000, 0, 0, 0, 0, 0)       # 50 Hz
        assert _ack(a, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_ACCEPTED
        b.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1)           # 4 Hz
        time.sleep(0.5)
        now_ms = _wait(a, "ATTITUDE", 5).time_boot_ms
        t0, t1 = now_ms + 1000, now_ms + 1000 + int(WINDOW_S * 1000)
        ta = _attitude_times(a, t0, t1, 30)
        tb = _attitude_times(b, t0, t1, 10)
        # tolerance: 5 % (lost datagrams under load) and one message per window edge
        assert abs(len(ta) - 50 * WINDOW_S) <= 0.05 * 50 * WINDOW_S + 1, len(ta)
        assert abs(len(tb) - 4 * WINDOW_S) <= 1, len(tb)
        for c, want in ((a, 20_000), (b, 250_000)):
            c.mav.command_long_send(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                    mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
            mi = _wait(c, "MESSAGE_INTERVAL", 10, lambda m: m.message_id == mavlink.MAVLINK_MSG_ID_ATTITUDE)
            assert mi is not None and mi.interval_us == want
    finally:
        a.close()
        b.close()
        proc.stop()
    assert proc.stats()["counters"]["handler_ex"] == 0


def test_px4_offboard_prestream_and_loss_timeout():
    proc = SitlProcess(clock="realtime", extra_args=["--dialect", "px4", "--armed",
                                                     "--param", "COM_OF_LOSS_T=1.0",
                                                     "--param", "COM_OBL_RC_ACT=5"]).start()
    c = _client(proc.port, 255)
    q = roll_pitch_yaw_to_quaternion(math.radians(5), math.radians(2), 0.0)
    try:
        hb = _hello(c)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4, proc.log()
        c.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0)
        assert _ack(c, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        # stream setpoints at 10 Hz (wall) for 1 s, then ask again while streaming
        for _ in range(10):
            c.mav.set_attitude_target_send(0, 1, 1, 7, q, 0, 0, 0, 0.6)
            time.sleep(0.1)
        c.mav.set_attitude_target_send(0, 1, 1, 7, q, 0, 0, 0, 0.6)
        c.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0)
        assert _ack(c, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
        assert _wait(c, "HEARTBEAT", 5, lambda m: px4_split(m.custom_mode)[0] == PX4_MAIN_OFFBOARD) is not None
        # stop streaming: Hold (AUTO.LOITER) after COM_OF_LOSS_T
        txt = _wait(c, "STATUSTEXT", 10, lambda m: "Offboard signal lost" in m.text)
        assert txt is not None
        assert _wait(c, "HEARTBEAT", 5, lambda m: px4_split(m.custom_mode) == (4, 3)) is not None
    finally:
        c.close()
        proc.stop()
    st = proc.stats()
    assert st["counters"]["ofb_rej"] == 1 and st["counters"]["ofb_loss"] == 1
    t_loss = [t for t, name, why in st["mode_changes"] if "offboard loss" in why]
    assert len(t_loss) == 1


def test_ekf_origin_option_moves_local_position_only():
    import numpy as np

    from companion import frames

    origin = (47.397742, 8.545594, 0.0)
    ekf = frames.enu_to_geodetic(np.array([300.0, -400.0, 0.0]), *origin)  # 500 m from the mission origin
    proc = SitlProcess(clock="realtime", model="kinematic",
                       extra_args=["--ekf-origin", f"{ekf[0]:.9f},{ekf[1]:.9f},{ekf[2]:.3f}"]).start()
    c = _client(proc.port, 255)
    try:
        assert _hello(c) is not None, proc.log()
        o = _wait(c, "GPS_GLOBAL_ORIGIN", 10)
        assert o is not None and (o.latitude, o.longitude) == (int(round(ekf[0] * 1e7)), int(round(ekf[1] * 1e7)))
        glob: dict[int, dict] = {}
        pairs = []
        deadline = time.monotonic() + 20
        while len(pairs) < 20 and time.monotonic() < deadline:
            m = c.recv_match(type=["GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.2)
            if m is None:
                continue
            seen = glob.setdefault(m.time_boot_ms, {})
            seen[m.get_type()] = m
            if len(seen) == 2:  # both messages of one physics step
                pairs.append((seen["GLOBAL_POSITION_INT"], seen["LOCAL_POSITION_NED"]))
        assert len(pairs) >= 20
        for g, loc in pairs:
            # the global fix seen from the EKF origin = LOCAL_POSITION_NED (tolerance 0.05 m: 1e-7 deg rounding)
            enu = frames.geodetic_to_enu(g.lat / 1e7, g.lon / 1e7, g.alt / 1000.0, *ekf)
            assert abs(loc.x - enu[1]) < 0.05 and abs(loc.y - enu[0]) < 0.05 and abs(loc.z + enu[2]) < 0.05
            # and it is 400 m north / 300 m west of where the mission-origin frame puts it
            m_enu = frames.geodetic_to_enu(g.lat / 1e7, g.lon / 1e7, g.alt / 1000.0, *origin)
            assert abs((loc.x - m_enu[1]) - 400.0) < 0.1 and abs((loc.y - m_enu[0]) + 300.0) < 0.1
    finally:
        c.close()
        proc.stop()
