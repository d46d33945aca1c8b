"""Input validation of the companion's MAVLink link (companion.link.AutopilotLink): only the
autopilot's decodable, finite telemetry is taken, each UDP datagram is decoded on its own, and
everything dropped is counted (real UDP sockets on loopback, no autopilot process)."""

from __future__ import annotations

import socket
import time

import pytest

from companion.constants import MAVLINK_MAX_DECODE_BYTES
from companion.link import AutopilotLink
from sitl.mavlink_surface import mavlink


@pytest.fixture()
def link():
    lk = AutopilotLink("udpout:127.0.0.1:9", target_system=1)
    lk.heartbeat()                      # binds the link's UDP socket (udpout: on first send)
    yield lk
    lk.close()


def _send_all(link, datagrams) -> None:
    port = link.conn.port.getsockname()[1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))
    time.sleep(0.05)


def _lp(sysid: int, x: float):
    g = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return bytes(g.local_position_ned_encode(1000, x, 2.0, -100.0, 25.0, 0.0, 0.0).pack(g))


def test_only_the_autopilots_finite_telemetry_is_taken_the_rest_counted(link):
    good = _lp(1, 10.0)
    _send_all(link, [_lp(7, 99.0),                 # another system
                     _lp(1, float("nan")),         # NaN
                     _lp(1, 1e9),                  # absurd
                     b"\x00garbage\xfd\x09",       # undecodable
                     good])
    n = link.drain()
    assert n == 1 and link.last["LOCAL_POSITION_NED"].x == pytest.approx(10.0)
    r = link.rx_rejected
    assert r["other_sender"] == 1 and r["bad_fields"] == 2 and r["bad_data"] >= 1 and r["partial"] == 1
    assert link.rx_dgrams == 5 and link.rx_dgrams_rejected == 4


def test_a_truncated_frame_does_not_swallow_the_next_datagram(link):
    good = _lp(1, 42.0)
    trunc = _lp(1, 1.0)[:8]                       # header says 28 payload bytes; only 8 bytes arrive
    _send_all(link, [trunc, good])
    assert link.drain() == 1 and link.last["LOCAL_POSITION_NED"].x == pytest.approx(42.0)
    assert link.rx_rejected["partial"] == 1 and link.rx_dgrams_rejected == 1
    # pymavlink's stream parser, fed the same two datagrams, loses the good frame
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    got = (mav.parse_buffer(trunc) or []) + (mav.parse_buffer(good) or [])
    assert not any(m.get_type() == "LOCAL_POSITION_NED" for m in got)


def test_an_oversize_datagram_is_dropped_undecoded_even_if_it_holds_good_frames(link):
    """Issue 13 (realtime fuzz): decoding 64 kB datagrams stalled the companion's loop for seconds;
    nothing an autopilot sends is over MAVLINK_MAX_DECODE_BYTES, so such a datagram is counted, not parsed."""
    good = _lp(1, 7.0)
    big = good * (MAVLINK_MAX_DECODE_BYTES // len(good) + 1)        # valid frames, but too many bytes
    assert len(big) > MAVLINK_MAX_DECODE_BYTES
    at_limit = good * (MAVLINK_MAX_DECODE_BYTES // len(good))
    _send_all(link, [big, at_limit])
    n = link.drain()
    assert n == MAVLINK_MAX_DECODE_BYTES // len(good)               # only the datagram at the bound decoded
    assert link.rx_rejected["oversize"] == 1 and link.rx_dgrams == 2 and link.rx_dgrams_rejected == 1


def test_a_signed_link_drops_what_is_not_a_signed_frame_before_parsing_it():
    """Issue 13 (realtime fuzz): on a signed link, a datagram that does not start with a signed
    MAVLink 2 header (garbage, MAVLink 1, unsigned MAVLink 2) is counted ``not_signed`` without
    pymavlink scanning it; a correctly signed frame is still admitted."""
    key = bytes(range(32))
    lk = AutopilotLink("udpout:127.0.0.1:9", target_system=1, signing_key=key)
    try:
        lk.heartbeat()
        g = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        g.signing.secret_key, g.signing.link_id, g.signing.sign_outgoing = key, 1, True
        g.signing.timestamp = lk.mav.signing.timestamp + 10
        signed = bytes(g.local_position_ned_encode(1000, 5.0, 2.0, -100.0, 25.0, 0.0, 0.0).pack(g))
        assert signed[0] == 0xFD and signed[2] & 0x01
        _send_all(lk, [b"\x00garbage" * 8, _lp(1, 1.0), signed[:20], signed])
        n = lk.drain()
        assert n == 1 and lk.last["LOCAL_POSITION_NED"].x == pytest.approx(5.0)
        assert lk.rx_rejected["not_signed"] == 3 and lk.rx_dgrams == 4 and lk.rx_dgrams_rejected == 3
        assert lk.rx_rejected["bad_data"] == 0          # nothing reached pymavlink's byte scan
    finally:
        lk.close()
