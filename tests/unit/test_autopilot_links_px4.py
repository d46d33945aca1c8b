"""SITL autopilot: stream rates per link, and the px4 dialect (pure surface, no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.dialects import (
    PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_SUB_AUTO_LOITER, PX4_SUB_AUTO_RTL, OffboardSignal, px4_custom_mode,
    px4_split,
)
from sitl.mavlink_surface import (
    MODE_FBWA, MODE_GUIDED, MODE_LOITER, MODE_RTL, AutopilotSurface, SurfaceConfig, VehicleState, mavlink,
    roll_pitch_yaw_to_quaternion,
)

A, B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)
RATE_HZ = 100


def _state():
    return VehicleState(np.array([0.0, 0.0, 100.0]), np.array([0.0, 25.0, 0.0]), 0.0, 0.0, 0.0,
                        airspeed_mps=25.0, throttle=0.4)


def _gcs(sysid=255):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)


def _feed(ap, msg, now_us, link, g=None):
    g = g or _gcs()
    return ap.handle_datagram(bytes(msg.pack(g)), now_us, link=link)


def _count(ap, seconds, t0_us, name):
    n: dict = {}
    for k in range(1, int(seconds * RATE_HZ) + 1):
        _, per = ap.tick_links(t0_us + k * 1_000_000 // RATE_HZ, _state())
        for link, msgs in per.items():
            n[link] = n.get(link, 0) + sum(m.get_type() == name for m in msgs)
    return n


def test_each_link_keeps_its_own_rates():
    ap = AutopilotSurface(SurfaceConfig(sysid=1))
    ap.tick(0, _state())
    g = _gcs()
    _feed(ap, g.heartbeat_encode(6, 8, 0, 0, 0), 0, A)
    _feed(ap, g.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000, 0, 0, 0, 0, 0), 0, A)  # 50 Hz
    _feed(ap, g.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1), 0, B)       # 4 Hz
    n = _count(ap, 2.0, 0, "ATTITUDE")
    # +-1: a message at each edge of the counting window; default link: SR_ATTITUDE 25 Hz, unchanged
    assert abs(n[A] - 100) <= 1 and abs(n[B] - 8) <= 1 and abs(n[None] - 50) <= 1, n
    # SR_* from B: B only; GET_MESSAGE_INTERVAL answers the asking link's interval
    _feed(ap, g.param_set_encode(1, 1, b"SR_ATTITUDE", 10.0, mavlink.MAV_PARAM_TYPE_REAL32), 2_000_000, B)
    n = _count(ap, 1.0, 2_000_000, "ATTITUDE")
    assert abs(n[A] - 50) <= 1 and abs(n[B] - 10) <= 1 and abs(n[None] - 25) <= 1, n
    for link, want in ((A, 20_000), (B, 100_000)):
        out = _feed(ap, g.command_long_encode(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                              mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0), 3_000_000, link)
        mi = [m for m in out if m.get_type() == "MESSAGE_INTERVAL"][0]
        ack = [m for m in out if m.get_type() == "COMMAND_ACK"][0]
        assert mi.interval_us == want and ack.result == mavlink.MAV_RESULT_ACCEPTED
    # -1 disables, 0 restores the default of that link
    _feed(ap, g.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavlink.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0), 3_000_000, A)
    assert _count(ap, 1.0, 3_000_000, "ATTITUDE").get(A, 0) == 0
    _feed(ap, g.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0), 4_000_000, A)
    assert abs(_count(ap, 1.0, 4_000_000, "ATTITUDE")[A] - 10) <= 1  # SR_ATTITUDE is now 10 (set by B)
    # unknown message id: MESSAGE_INTERVAL 0 (not available) + DENIED
    out = _feed(ap, g.command_long_encode(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 9999, 0, 0, 0, 0, 0, 0),
                5_000_000, A)
    assert [m.interval_us for m in out if m.get_type() == "MESSAGE_INTERVAL"] == [0]
    assert out[0].result == mavlink.MAV_RESULT_DENIED or out[-1].result == mavlink.MAV_RESULT_DENIED


def test_forgotten_link_falls_back_to_default():
    ap = AutopilotSurface(SurfaceConfig(sysid=1))
    g = _gcs()
    _feed(ap, g.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1), 0, A)
    assert ap.links.scheduler(A).interval_us["ATTITUDE"] == 250_000
    ap.links.forget(A)
    assert A not in ap.links and ap.links.scheduler(A) is ap.streams


# ------------------------------------------------------------------ px4
def test_px4_custom_mode_encoding():
    assert px4_custom_mode(PX4_MAIN_OFFBOARD) == 6 << 16
    assert px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER) == (4 << 16) | (3 << 24)
    assert px4_split(px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL)) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL)
    ap = AutopilotSurface(SurfaceConfig(sysid=1, dialect="px4", armed=True))
    hb = ap._heartbeat(None, 0)
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and px4_split(hb.custom_mode) == (3, 0)  # POSCTL
    assert "COM_OF_LOSS_T" in ap.params and ap.params.get("COM_OF_LOSS_T") == 1.0
    with pytest.raises(ValueError):
        AutopilotSurface(SurfaceConfig(dialect="inav"))


class _Px4:
    def __init__(self, **params):
        self.ap = AutopilotSurface(SurfaceConfig(sysid=1, dialect="px4", armed=True))
        for k, v in params.items():
            self.ap.params.set(k, v)
        self.g = _gcs()
        self.t = 0
        self.ap.tick(0, _state())
        self.q = roll_pitch_yaw_to_quaternion(0.1, 0.02, 0.0)

    def advance(self, seconds, setpoint_hz=0.0):
        step = 1_000_000 // RATE_HZ
        every = int(round(RATE_HZ / setpoint_hz)) if setpoint_hz else 0
        for k in range(int(seconds * RATE_HZ)):
            self.t += step
            if every and k % every == 0:
                self.feed(self.g.set_attitude_target_encode(0, 1, 1, 7, self.q, 0, 0, 0, 0.6))
            self.ap.tick(self.t, _state())

    def feed(self, msg):
        return self.ap.handle_datagram(bytes(msg.pack(self.g)), self.t, link=A)

    def offboard(self):
        # PX4's own form: DO_SET_MODE param1 custom-enabled, param2 main mode, param3 sub mode
        out = self.feed(self.g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, PX4_MAIN_OFFBOARD,
                                                   0, 0, 0, 0, 0))
        return [m for m in out if m.get_type() == "COMMAND_ACK"][-1].result


def test_px4_offboard_needs_a_setpoint_stream_above_2hz():
    r = _Px4()
    assert r.offboard() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and r.ap.mode == MODE_FBWA
    r.advance(3.0, setpoint_hz=1.0)  # 1 Hz: too slow
    assert r.offboard() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and r.ap.counters["ofb_rej"] == 2
    r.advance(2.0, setpoint_hz=5.0)  # 5 Hz: accepted
    assert r.offboard() == mavlink.MAV_RESULT_ACCEPTED and r.ap.mode == MODE_GUIDED
    assert px4_split(r.ap._heartbeat(None, 0).custom_mode) == (PX4_MAIN_OFFBOARD, 0)
    r.advance(0.5, setpoint_hz=5.0)
    assert r.ap.nav_target(_state()).kind == "attitude"  # SET_ATTITUDE_TARGET flown in OFFBOARD
    # SET_MODE with the full custom_mode works too (stream still going)
    r.advance(0.5, setpoint_hz=5.0)
    out = r.feed(r.g.set_mode_encode(1, 1, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)))
    assert out[-1].result == mavlink.MAV_RESULT_ACCEPTED and r.ap.mode == MODE_LOITER


@pytest.mark.parametrize("action, fallback", [(5, MODE_LOITER), (3, MODE_RTL), (0, MODE_FBWA), (4, MODE_LOITER)])
def test_px4_offboard_loss_after_com_of_loss_t(action, fallback):
    r = _Px4(COM_OF_LOSS_T=1.5, COM_OBL_RC_ACT=action)
    r.advance(1.0, setpoint_hz=10.0)
    assert r.offboard() == mavlink.MAV_RESULT_ACCEPTED
    r.advance(1.0, setpoint_hz=10.0)
    t_last = r.ap.offboard.times_us[-1]
    r.advance(1.4)  # 1.4 s (+ up to one 0.1 s stream period) without setpoints: still OFFBOARD
    assert r.ap.mode == MODE_GUIDED and r.ap.counters["ofb_loss"] == 0
    r.advance(0.2)
    assert r.ap.mode == fallback and r.ap.counters["ofb_loss"] == 1
    t_switch, _, reason = r.ap.mode_log[-1]
    assert t_switch * 1e6 - t_last == pytest.approx(1.5e6, abs=1e6 / RATE_HZ)  # within one 100 Hz step
    assert "offboard loss" in reason


def test_offboard_signal_rules():
    s = OffboardSignal()
    for t in (0, 400_000, 800_000):
        s.setpoint(t)
    assert s.streaming(900_000) and not s.streaming(1_300_000)
    s2 = OffboardSignal()
    for t in (0, 600_000, 700_000):
        s2.setpoint(t)
    assert not s2.streaming(750_000)  # one gap of 0.6 s: below 2 Hz
    assert s.lost(1_800_000, 1_000_000) and not s.lost(1_700_000, 1_000_000)
