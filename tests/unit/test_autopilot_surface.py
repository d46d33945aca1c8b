"""Unit tests of the pure MAVLink surface (no sockets, no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.mavlink_surface import (
    COUNTER_NAMES, MODE_FBWA, MODE_GUIDED, MODE_LOITER, MODE_MANUAL, MODE_RTL, AutopilotSurface,
    StreamScheduler, SurfaceConfig, VehicleState, mavlink, quaternion_to_roll_pitch,
    roll_pitch_yaw_to_quaternion,
)

GCS_SYS, GCS_COMP = 255, 190


def _state(e=0.0, n=0.0, u=100.0, roll=0.0, pitch=0.0, yaw=0.0):
    return VehicleState(np.array([e, n, u]), np.array([0.0, 25.0, 0.0]), roll, pitch, yaw,
                        airspeed_mps=25.0, throttle=0.4)


def _gcs():
    return mavlink.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)


def _feed(ap: AutopilotSurface, msg, now_us=0):
    """Pack a message as a GCS would and hand the bytes to the surface."""
    return ap.handle_datagram(bytes(msg.pack(_gcs())), now_us)


def _types(msgs):
    return [m.get_type() for m in msgs]


@pytest.fixture
def ap():
    a = AutopilotSurface(SurfaceConfig(sysid=3))
    a.tick(0, _state())
    return a


def test_quaternion_roundtrip(rng):
    for _ in range(200):
        r, p, y = rng.uniform(-1.4, 1.4), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        q = roll_pitch_yaw_to_quaternion(r, p, y)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        r2, p2 = quaternion_to_roll_pitch(tuple(q))
        assert r2 == pytest.approx(r, abs=1e-9) and p2 == pytest.approx(p, abs=1e-9)


def test_heartbeat_is_arduplane_fixed_wing(ap):
    hb = ap._heartbeat(None, 0)
    assert hb.type == mavlink.MAV_TYPE_FIXED_WING
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == MODE_FBWA
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arm_and_mode_commands(ap):
    g = _gcs()
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    ack = [m for m in out if m.get_type() == "COMMAND_ACK"][0]
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == GCS_SYS
    assert ap.armed and ap._heartbeat(None, 0).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    for mode in (MODE_GUIDED, MODE_LOITER, MODE_RTL, MODE_MANUAL, MODE_FBWA):
        out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 0, 0, 0, 0, 0))
        assert ap.mode == mode and out[-1].result == mavlink.MAV_RESULT_ACCEPTED
    out = _feed(ap, g.set_mode_encode(3, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED))
    assert ap.mode == MODE_GUIDED and "COMMAND_ACK" in _types(out)
    # a mode ArduPlane has but this autopilot does not fly -> FAILED, mode unchanged
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                          mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10, 0, 0, 0, 0, 0))
    assert ap.mode == MODE_GUIDED and out[-1].result == mavlink.MAV_RESULT_FAILED


def test_unsupported_and_wrong_target(ap):
    g = _gcs()
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_UNSUPPORTED and ap.counters["unsup_cmd"] == 1
    out = _feed(ap, g.command_long_encode(9, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert out == [] and not ap.armed and ap.counters["wrong_tgt"] == 1


def test_request_message_and_interval(ap):
    g = _gcs()
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                          mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    assert _types(out) == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert out[1].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                          mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
    assert _types(out) == ["COMMAND_ACK", "HOME_POSITION"]
    # ATTITUDE at 50 Hz: over 1 s of 120 Hz ticks, 50 +- 1 messages
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                          mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_ACCEPTED
    n = sum(_types(ap.tick(k * 1_000_000 // 120, _state())).count("ATTITUDE") for k in range(1, 121))
    assert abs(n - 50) <= 1
    _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavlink.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0))
    n = sum(_types(ap.tick(1_000_000 + k * 1_000_000 // 120, _state())).count("ATTITUDE") for k in range(1, 121))
    assert n == 0


def test_timesync_answers_requests(ap):
    out = _feed(ap, _gcs().timesync_encode(0, 123456789), now_us=2_000_000)
    assert _types(out) == ["TIMESYNC"] and out[0].ts1 == 123456789 and out[0].tc1 == 2_000_000_000
    assert _feed(ap, _gcs().timesync_encode(5, 1)) == []  # a reply to someone: ignored


def test_param_protocol(ap):
    g = _gcs()
    out = _feed(ap, g.param_request_list_encode(3, 1))
    assert len(out) == len(ap.params) and all(m.param_count == len(ap.params) for m in out)
    names = [m.param_id for m in out]
    assert "GUID_TIMEOUT" in names and "SR_ATTITUDE" in names and "HOME_LAT" in names
    out = _feed(ap, g.param_request_read_encode(3, 1, b"GUID_TIMEOUT", -1))
    assert out[0].param_value == pytest.approx(3.0)
    out = _feed(ap, g.param_set_encode(3, 1, b"GUID_TIMEOUT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32))
    assert out[-1].param_value == pytest.approx(1.5) and ap.guided_timeout_us == 1_500_000
    for bad in (float("nan"), -1.0, 1e9):
        out = _feed(ap, g.param_set_encode(3, 1, b"GUID_TIMEOUT", bad, mavlink.MAV_PARAM_TYPE_REAL32))
        assert [m for m in out if m.get_type() == "PARAM_VALUE"][0].param_value == pytest.approx(1.5)
    assert ap.counters["param_rej"] == 3
    # a stream rate param changes the stream
    _feed(ap, g.param_set_encode(3, 1, b"SR_ATTITUDE", 10.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert ap.streams.interval_us["ATTITUDE"] == 100_000


def test_mission_protocol_empty(ap):
    out = _feed(ap, _gcs().mission_request_list_encode(3, 1, 0))
    assert _types(out) == ["MISSION_COUNT"] and out[0].count == 0


def _guided(ap):
    _feed(ap, _gcs().set_mode_encode(3, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED))


def _att(roll, pitch, thrust, target=3, mask=7, q=None):
    q = roll_pitch_yaw_to_quaternion(roll, pitch, 0.0) if q is None else q
    return _gcs().set_attitude_target_encode(0, target, 1, mask, q, 0, 0, 0, thrust)


def test_guided_setpoint_and_timeout(ap):
    _guided(ap)
    st = _state()
    assert ap.nav_target(st).kind == "loiter"  # GUIDED before any setpoint: loiter here
    _feed(ap, _att(math.radians(30), math.radians(3), 0.6), now_us=1_000_000)
    t = ap.nav_target(st)
    assert t.kind == "attitude" and t.roll_rad == pytest.approx(math.radians(30), abs=1e-6)
    assert t.pitch_rad == pytest.approx(math.radians(3), abs=1e-6) and t.throttle == pytest.approx(0.6)
    # holds until exactly GUID_TIMEOUT (3 s) after the setpoint, then LOITER + STATUSTEXT
    assert ap.mode == MODE_GUIDED
    ap.tick(3_999_999, st)
    assert ap.mode == MODE_GUIDED
    out = ap.tick(4_000_000, st)
    assert ap.mode == MODE_LOITER and ap.counters["guid_tmo"] == 1
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert any("timeout" in t and "LOITER" in t for t in texts)
    assert ap.nav_target(st).kind == "loiter"


def test_bad_setpoints_counted(ap):
    _guided(ap)
    nan = float("nan")
    _feed(ap, _att(0.1, 0.0, nan))
    _feed(ap, _att(0.1, 0.0, 1.5))
    _feed(ap, _att(0.1, 0.0, -0.1))
    _feed(ap, _att(0.1, 0.0, 0.5, q=[nan, 0, 0, 0]))
    _feed(ap, _att(0.1, 0.0, 0.5, q=[0.0, 0.0, 0.0, 0.0]))
    _feed(ap, _att(0.1, 0.0, 0.5, q=[2.0, 0.0, 0.0, 0.0]))
    assert ap.counters["bad_setpt"] == 6 and ap.setpoint is None
    _feed(ap, _att(0.1, 0.0, 0.5, target=7))
    assert ap.counters["wrong_tgt"] == 1 and ap.setpoint is None
    # beyond the 45 deg bank limit: accepted, clamped, counted
    _feed(ap, _att(math.radians(80), 0.0, 0.5))
    assert ap.setpoint.roll_rad == pytest.approx(math.radians(45)) and ap.counters["clamp_setp"] == 1
    # attitude-ignore bit: quaternion not used (may be NaN), thrust updates
    _feed(ap, _att(0.0, 0.0, 0.7, mask=7 | 128, q=[nan, nan, nan, nan]))
    assert ap.setpoint.throttle == pytest.approx(0.7) and ap.setpoint.roll_rad == pytest.approx(math.radians(45))


def test_setpoint_outside_guided_ignored(ap):
    _feed(ap, _att(0.3, 0.0, 0.5))
    assert ap.setpoint is None and ap.counters["ign_mode"] == 1


def test_malformed_frames_counted_never_raise(ap, rng):
    good = bytes(_gcs().heartbeat_encode(6, 8, 0, 0, 0, 3).pack(_gcs()))
    n = 3000
    for i in range(n):
        kind = i % 4
        if kind == 0:
            data = rng.bytes(int(rng.integers(0, 300)))
        elif kind == 1:
            data = good[: int(rng.integers(1, len(good)))]
        elif kind == 2:
            b = bytearray(good)
            b[int(rng.integers(1, len(b)))] ^= int(rng.integers(1, 256))
            data = bytes(b)
        else:
            data = bytes([253]) + rng.bytes(int(rng.integers(0, 40)))
        ap.handle_datagram(data, 0)
    c = ap.counters
    assert c["handler_ex"] == 0
    assert c["bad_frames"] + c["trunc"] + c["bad_dgram"] >= n * 0.9
    # and a good frame still goes through afterwards
    before = c["rx_msgs"]
    ap.handle_datagram(good, 0)
    assert c["rx_msgs"] == before + 1


def test_counters_stream_as_named_value_int(ap):
    out = _feed(ap, _gcs().command_long_encode(3, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                               mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT, 0, 0, 0, 0, 0, 0))
    names = {m.name for m in out if m.get_type() == "NAMED_VALUE_INT"}
    assert names == set(COUNTER_NAMES)


def test_stream_scheduler_rates():
    s = StreamScheduler()
    s.set_rate_hz("A", 25.0)
    s.set_rate_hz("B", 1.0)
    counts = {"A": 0, "B": 0}
    for k in range(1200):  # 10 s at 120 Hz
        for name in s.due(k * 1_000_000 // 120):
            counts[name] += 1
    assert abs(counts["A"] - 250) <= 1 and abs(counts["B"] - 10) <= 1


def test_command_int_set_home_and_home_position(ap):
    g = _gcs()
    lat, lon = 47.398742, 8.546594  # about 111 m north, 75 m east of the origin
    out = _feed(ap, g.command_int_encode(3, 1, 0, mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0,
                                         int(lat * 1e7), int(lon * 1e7), 20.0))
    assert out[-1].get_type() == "COMMAND_ACK" and out[-1].result == mavlink.MAV_RESULT_ACCEPTED
    e, n, u = ap.home_enu_m
    assert n == pytest.approx(111.2, abs=0.5) and e == pytest.approx(75.5, abs=0.5) and u == pytest.approx(20.0)
    # RTL now loiters about the new home
    _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0))
    t = ap.nav_target(_state())
    assert t.kind == "loiter" and t.center_enu_m == pytest.approx((e, n))
    assert t.alt_m == pytest.approx(20.0 + ap.params.get("RTL_ALTITUDE"))
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
    hp = [m for m in out if m.get_type() == "HOME_POSITION"][0]
    assert hp.latitude == int(round(lat * 1e7)) or abs(hp.latitude - lat * 1e7) <= 1
    # NaN home refused
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0,
                                          float("nan"), 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_DENIED and ap.counters["bad_cmd"] == 1


def test_request_data_stream_and_default_interval(ap):
    g = _gcs()
    _feed(ap, g.request_data_stream_encode(3, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1))
    assert ap.streams.interval_us["ATTITUDE"] == 250_000
    _feed(ap, g.request_data_stream_encode(3, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0))
    assert "GLOBAL_POSITION_INT" not in ap.streams.interval_us
    # interval 0 = back to the parameter's default rate
    _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0, 0, 0, 0, 0, 0))
    assert ap.streams.interval_us["GLOBAL_POSITION_INT"] == 40_000  # SR_GLOBAL_POS 25 Hz
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                          mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0))
    mi = [m for m in out if m.get_type() == "MESSAGE_INTERVAL"][0]
    assert mi.interval_us == 250_000
    # a message we cannot stream
    out = _feed(ap, g.command_long_encode(3, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                          mavlink.MAVLINK_MSG_ID_RAW_IMU, 1000, 0, 0, 0, 0, 0))
    assert out[-1].result == mavlink.MAV_RESULT_DENIED


def test_ftp_is_nacked(ap):
    payload = [0] * 251
    payload[0], payload[2], payload[3] = 7, 5, 4  # seq 7, session 5, OpenFileRO
    out = _feed(ap, _gcs().file_transfer_protocol_encode(0, 3, 1, payload))
    assert _types(out) == ["FILE_TRANSFER_PROTOCOL"]
    p = out[0].payload
    assert p[0] == 8 and p[3] == 129 and p[5] == 4 and p[12] == 10  # seq+1, NAK, req opcode, FileNotFound
