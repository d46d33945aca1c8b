"""MAVLink identity and hygiene of companion.link.AutopilotLink (issue 12 item 2): system id = the
aircraft's, component 191, 1 Hz HEARTBEAT, mode / armed from the autopilot component's HEARTBEAT
only, origins, engage requests, stream requests and rate checks (real UDP sockets on loopback, a
scripted peer instead of an autopilot process)."""

from __future__ import annotations

import logging
import socket
import time

import pytest

from companion.dialect import px4
from companion.link import AutopilotLink
from companion.streams import RateMeter, message_interval_us, stream_shortfalls
from pymavlink.dialects.v20 import ardupilotmega as mavlink

SYSID = 7


class Peer:
    """A UDP socket the link sends to (udpout), with MAVLink encoders for any (sysid, compid)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.port = self.sock.getsockname()[1]
        self.link_addr = None

    def enc(self, sysid=SYSID, compid=1):
        return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def send(self, link, *msgs, sysid=SYSID, compid=1) -> None:
        g = self.enc(sysid, compid)
        addr = ("127.0.0.1", link.conn.port.getsockname()[1])
        for m in msgs:
            self.sock.sendto(bytes(m.pack(g)), addr)
        time.sleep(0.05)

    def recv_all(self) -> list:
        dec = mavlink.MAVLink(None)
        out = []
        self.sock.settimeout(0.1)
        while True:
            try:
                data = self.sock.recv(65535)
            except (socket.timeout, TimeoutError):
                return out
            out.extend(dec.parse_buffer(data) or [])


@pytest.fixture()
def peer():
    p = Peer()
    yield p
    p.sock.close()


@pytest.fixture()
def link(peer):
    lk = AutopilotLink(f"udpout:127.0.0.1:{peer.port}", target_system=SYSID)
    lk.heartbeat()                       # binds the link's socket
    yield lk
    lk.close()


def hb(enc, mtype=mavlink.MAV_TYPE_FIXED_WING, custom=15, armed=True, ap=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return enc.heartbeat_encode(mtype, ap, base, custom, mavlink.MAV_STATE_ACTIVE)


def test_identity_is_the_aircrafts_system_and_the_onboard_computer_component(link, peer):
    msgs = peer.recv_all()
    h = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(h) == 1
    assert (h[0].get_srcSystem(), h[0].get_srcComponent()) == (SYSID, 191)
    assert h[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and h[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID


def test_own_heartbeat_at_1_hz_from_drain(link, peer):
    now = [100.0]
    link.monotonic = lambda: now[0]
    link.heartbeat()                     # at 100.0: the next is due at 101.0
    peer.recv_all()
    for k in range(1, 31):               # 3 s of 10 Hz cycles after it
        now[0] = 100.0 + k / 10
        link.drain()
    sent = sum(m.get_type() == "HEARTBEAT" for m in peer.recv_all())
    assert sent == 3                     # at 101.0, 102.0, 103.0
    link.auto_heartbeat = False
    now[0] = 110.0
    link.drain()
    assert not peer.recv_all()


def test_mode_and_armed_only_from_the_autopilot_components_heartbeat(link, peer):
    g = peer.enc()
    peer.send(link, hb(g, custom=15, armed=True))
    link.drain()
    assert link.autopilot_mode == 15 and link.autopilot_mode_name == "GUIDED" and link.armed is True
    # six heartbeats from a gimbal (component 154) in MANUAL, disarmed: not an observation
    peer.send(link, *[hb(peer.enc(SYSID, 154), mtype=mavlink.MAV_TYPE_GIMBAL, custom=0, armed=False,
                         ap=mavlink.MAV_AUTOPILOT_INVALID) for _ in range(6)], compid=154)
    # a GCS-typed heartbeat on component 1, and one with MAV_AUTOPILOT_INVALID: neither
    peer.send(link, hb(g, mtype=mavlink.MAV_TYPE_GCS, custom=0), hb(g, custom=0, ap=mavlink.MAV_AUTOPILOT_INVALID))
    link.drain()
    assert link.autopilot_mode == 15 and link.armed is True
    assert link.hb_ignored == 8 and link.rx_rejected["other_component"] == 6
    assert link.last["HEARTBEAT"].get_srcComponent() == 1
    peer.send(link, hb(g, custom=11, armed=False))      # the autopilot: RTL, disarmed
    link.drain()
    assert link.autopilot_mode_name == "RTL" and link.armed is False


def test_an_accepted_do_set_mode_ack_from_the_autopilot_is_the_mode(link, peer):
    # issue 13 item 2: ArduPilot answers ACCEPTED only after set_mode() switched: the companion
    # takes the mode from it (one HEARTBEAT period earlier); a refusal, another component's ACK, or
    # an ACK nobody asked for changes nothing
    g = peer.enc()
    peer.send(link, hb(g, custom=12))
    link.drain()
    link.request_mode_named("GUIDED")
    peer.send(link, g.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_FAILED, 0, 0, SYSID, 191))
    link.drain()
    assert link.autopilot_mode_name == "LOITER" and link.last_mode_ack == mavlink.MAV_RESULT_FAILED
    link.request_mode_named("GUIDED")
    peer.send(link, peer.enc(compid=154).command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED,
                                                             0, 0, SYSID, 191), compid=154)
    link.drain()
    assert link.autopilot_mode_name == "LOITER"
    peer.send(link, g.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, SYSID, 191))
    link.drain()
    assert link.autopilot_mode_name == "GUIDED" and link.last_mode_ack == mavlink.MAV_RESULT_ACCEPTED
    assert link.mode_from_ack == 1
    peer.send(link, hb(g, custom=12))       # the HEARTBEAT stays the authority on the mode
    link.drain()
    assert link.autopilot_mode_name == "LOITER"
    peer.send(link, g.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, SYSID, 191))
    link.drain()
    assert link.autopilot_mode_name == "LOITER" and link.mode_from_ack == 1     # not asked: ignored


@pytest.mark.parametrize("dialect, p2, p3", [(None, 15.0, 0.0), (px4(), 6.0, 0.0)])
def test_mode_request_fields_per_dialect(peer, dialect, p2, p3):
    lk = AutopilotLink(f"udpout:127.0.0.1:{peer.port}", target_system=SYSID, dialect=dialect, auto_heartbeat=False)
    try:
        lk.request_mode_named(lk.dialect.companion_mode)
        cmds = [m for m in peer.recv_all() if m.get_type() == "COMMAND_LONG"]
        assert len(cmds) == 1
        c = cmds[0]
        assert (c.command, c.target_system, c.target_component) == (176, SYSID, 1)
        assert (c.param1, c.param2, c.param3) == (1.0, p2, p3)
    finally:
        lk.close()


def test_origins_are_recorded(link, peer):
    g = peer.enc()
    peer.send(link, g.gps_global_origin_encode(473977420, 85455940, 488000, 0),
              g.home_position_encode(473980000, 85460000, 490000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0))
    link.drain()
    assert link.gps_origin.lat_deg == pytest.approx(47.397742) and link.gps_origin.alt_m == pytest.approx(488.0)
    assert link.home.lon_deg == pytest.approx(8.546) and link.home.alt_m == pytest.approx(490.0)


def test_engage_requests_to_the_companion_from_a_gcs(link, peer):
    gcs = peer.enc(255, 190)
    user1 = mavlink.MAV_CMD_USER_1
    peer.send(link, gcs.command_long_encode(SYSID, 191, user1, 0, 1, 0, 0, 0, 0, 0, 0),
              gcs.command_long_encode(SYSID, 191, user1, 0, 0.5, 0, 0, 0, 0, 0, 0),     # bad value
              gcs.command_long_encode(SYSID, 1, user1, 0, 1, 0, 0, 0, 0, 0, 0),         # to the autopilot
              gcs.param_set_encode(SYSID, 191, b"SKW_ENGAGE", 0.0, mavlink.MAV_PARAM_TYPE_INT8),
              sysid=255, compid=190)
    peer.recv_all()
    link.drain()
    reqs = link.pop_companion_requests()
    assert [(r.source, r.engage, r.src_system) for r in reqs] == [("command", True, 255), ("parameter", False, 255)]
    assert link.pop_companion_requests() == []
    assert link.rx_rejected["other_sender"] == 1
    back = peer.recv_all()
    acks = [(m.command, m.result) for m in back if m.get_type() == "COMMAND_ACK"]
    assert acks == [(user1, mavlink.MAV_RESULT_ACCEPTED), (user1, mavlink.MAV_RESULT_DENIED)]
    pv = [m for m in back if m.get_type() == "PARAM_VALUE"]
    assert len(pv) == 1 and pv[0].param_value == 0.0


def test_request_streams_interval_then_data_stream_fallback(link, peer):
    g = peer.enc()
    # the first SET_MESSAGE_INTERVAL is accepted, the second gets no answer
    peer.send(link, g.command_ack_encode(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                         SYSID, 191))
    peer.recv_all()
    how = link.request_streams({"ATTITUDE": 25.0, "VFR_HUD": 10.0}, timeout_s=0.1)
    assert how == {"ATTITUDE": "interval", "VFR_HUD": "data_stream"}
    sent = peer.recv_all()
    smi = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == 511]
    assert (smi[0].param1, smi[0].param2) == (mavlink.MAVLINK_MSG_ID_ATTITUDE, 40_000.0)
    assert all(m.param1 == mavlink.MAVLINK_MSG_ID_VFR_HUD and m.param2 == 100_000.0 for m in smi[1:])
    rds = [m for m in sent if m.get_type() == "REQUEST_DATA_STREAM"]
    assert len(rds) == 1 and rds[0].req_stream_id == mavlink.MAV_DATA_STREAM_EXTRA2 and rds[0].req_message_rate == 10
    assert rds[0].start_stop == 1 and rds[0].target_system == SYSID


def test_verify_streams_warns_below_80_percent(link, peer, caplog):
    now = [0.0]
    link.monotonic = lambda: now[0]
    link.auto_heartbeat = False
    g = peer.enc()
    link.streams_requested = {"ATTITUDE": 25.0, "VFR_HUD": 10.0}
    for k in range(21):                              # 2 s: ATTITUDE at 10 Hz (asked 25), VFR_HUD at 10 Hz
        now[0] = 0.1 * k
        peer.sock.sendto(bytes(g.attitude_encode(100 * k, 0, 0, 0, 0, 0, 0).pack(g)),
                         ("127.0.0.1", link.conn.port.getsockname()[1]))
        peer.sock.sendto(bytes(g.vfr_hud_encode(22.0, 22.0, 0, 50, 100.0, 0.0).pack(g)),
                         ("127.0.0.1", link.conn.port.getsockname()[1]))
        time.sleep(0.005)
        link.drain()
    rates = link.rx_rates_hz()
    assert rates["ATTITUDE"] == pytest.approx(10.0, rel=1e-6)           # from time_boot_ms
    assert rates["VFR_HUD"] == pytest.approx(10.0, rel=1e-6)            # no time_boot_ms: receive clock
    with caplog.at_level(logging.WARNING, logger="companion.link"):
        short = link.verify_streams()
    assert [s.message for s in short] == ["ATTITUDE"]
    assert "ATTITUDE: 10.0 Hz measured, 25 Hz requested" in caplog.text


# ----------------------------------------------------------------------------- pure rate meter
def test_rate_meter_uses_source_times_and_goes_to_zero_when_stale():
    m = RateMeter(window_s=5.0)
    for k in range(100):                             # 20 Hz source time, received in bursts of 10
        m.add("ATTITUDE", rx_s=float(k // 10), src_s=0.05 * k)
    assert m.rates_hz(9.0)["ATTITUDE"] == pytest.approx(20.0, rel=1e-9)
    assert m.rates_hz(14.5)["ATTITUDE"] == 0.0       # last received 5.5 s ago
    m.add("X", rx_s=0.0)
    assert m.rates_hz(0.0)["X"] == 0.0               # one sample: no rate


def test_shortfalls_and_interval():
    assert message_interval_us(25.0) == 40_000 and message_interval_us(3.0) == 333_333
    for bad in (0.0, -1.0, float("inf"), True):
        with pytest.raises(ValueError):
            message_interval_us(bad)
    s = stream_shortfalls({"A": 7.9, "B": 8.0}, {"A": 10.0, "B": 10.0, "C": 1.0})
    assert [(x.message, x.measured_hz) for x in s] == [("A", 7.9), ("C", 0.0)]


def test_stop_setpoints_ends_the_lockstep_repeat(link):
    class _Sp:
        type_mask, quaternion_wxyz, thrust = 7, (1.0, 0.0, 0.0, 0.0), 0.5

    link.send_setpoint(_Sp(), 1.0)
    assert link._last_setpoint is not None
    link.stop_setpoints()
    assert link._last_setpoint is None


def test_startup_waits_past_router_heartbeats_for_the_autopilots_own(link, peer):
    """CI failure of stop 20: behind MAVProxy the streams (and the router's own GCS HEARTBEAT) came
    before the autopilot's 1 Hz HEARTBEAT, and the start-up checks said ``autopilot_found = False``.
    The bounded wait reads past the router's HEARTBEAT and returns once the autopilot's arrives."""
    from companion.companion_setup import wait_autopilot_heartbeat
    gcs = peer.enc(sysid=255, compid=190)
    peer.send(link, gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0),
              sysid=255, compid=190)
    t0 = time.monotonic()
    assert not wait_autopilot_heartbeat(link, 0.3)          # only the router's: not found, bounded
    assert 0.25 <= time.monotonic() - t0 < 2.0
    assert link.autopilot_type is None
    peer.send(link, hb(peer.enc()))
    assert wait_autopilot_heartbeat(link, 3.0)
    assert link.autopilot_type == mavlink.MAV_TYPE_FIXED_WING and link.armed is True
