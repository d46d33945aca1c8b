"""Issue 13 rows 8, 14, 16 against a live SITL process (kinematic model, loopback UDP).

* row 8: a forged (unauthenticated / wrong-key) and a replayed lockstep GRANT are refused,
  counted, and the physics does not move;
* row 14: a signed command captured, the SITL restarted, the command replayed >= 11 s after
  capture: refused (counted in ``sig_replay``), the autopilot stays armed;
* row 16: a 5000-datagram burst: nothing lost in the kernel buffer, the excess rate-limited and
  counted, a heartbeat sent right after the burst is processed (its sender gets telemetry).
"""

from __future__ import annotations

import socket
import time

import pytest

from companion.signing import generate_key, signing_timestamp, write_key
from sitl import clock
from sitl.autopilot import RATE_LIMIT_BURST
from sitl.client import GCS_COMPID, GCS_SYSID, SitlProcess, connect_lockstep
from sitl.mavlink_surface import mavlink

pytestmark = pytest.mark.sitl

BURST = 5000                 #: datagrams in the row 16 burst
REPLAY_AFTER_S = 11.0        #: row 14: the replay comes this long after the capture


def _udp(timeout_s: float = 5.0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(timeout_s)
    return s


def test_forged_and_replayed_grants_refused_physics_does_not_move(tmp_path):
    key = generate_key()
    kf = write_key(tmp_path / "lockstep.key", key)
    proc = SitlProcess(model="kinematic", extra_args=["--lockstep-key", str(kf)]).start()
    sock = _udp(1.0)
    try:
        c = connect_lockstep(proc, lockstep_key=key)            # seq 1: one step
        c.step(10)                                               # seq 2
        before = next(iter(c.coord.step(1).values())).step_count  # seq 3
        addr = ("127.0.0.1", proc.lockstep_port)
        attacks = [clock.encode_grant(10**6, 12_000),            # row 8: unauthenticated, 100 s ahead
                   clock.encode_grant(10**6, 12_000, generate_key()),  # wrong key
                   clock.encode_grant(1, 1, key)]                # a captured old grant, replayed
        for a in attacks:
            sock.sendto(a, addr)
        with pytest.raises(socket.timeout):                      # none is answered
            sock.recv(100)
        after = next(iter(c.coord.step(1).values())).step_count
        assert after == before + 1                               # only the real grant stepped
        c.close()
    finally:
        sock.close()
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    assert st["lockstep_auth"] is True
    assert st["lockstep_unauth"] == 2 and st["lockstep_replays"] == 1
    assert st["steps"] == 1 + 10 + 1 + 1


def _signed_force_disarm(key: bytes, sysid: int) -> bytes:
    g = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    g.signing.secret_key = key
    g.signing.sign_outgoing = True
    g.signing.link_id = 3
    g.signing.timestamp = signing_timestamp(time.time())
    m = g.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
    return bytes(m.pack(g))


def _run_once(kf, key, frame: bytes | None) -> dict:
    proc = SitlProcess(model="kinematic", extra_args=["--armed", "--signing-key", str(kf)]).start()
    sock = _udp()
    try:
        c = connect_lockstep(proc, signing_key=key)
        if frame is not None:
            sock.sendto(frame, ("127.0.0.1", proc.port))
        c.step(12)                                 # inputs apply at the grant boundary
        c.close()
    finally:
        sock.close()
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    return st


def test_signed_command_replayed_after_restart_refused(tmp_path):
    key = generate_key()
    kf = write_key(tmp_path / "uav0.key", key)
    frame = _signed_force_disarm(key, 1)
    t_capture = time.monotonic()
    first = _run_once(kf, key, frame)              # the real command: accepted, disarms
    assert first["counters"]["sig_ok"] >= 1 and first["armed"] is False
    assert (tmp_path / "uav0.key.state").is_file()
    time.sleep(max(0.0, REPLAY_AFTER_S - (time.monotonic() - t_capture)))
    second = _run_once(kf, key, frame)             # restarted SITL, the captured frame replayed
    assert second["counters"]["sig_replay"] == 1
    assert second["armed"] is True


def test_burst_is_rate_limited_and_heartbeat_after_it_is_processed():
    proc = SitlProcess(clock="realtime", model="kinematic", extra_args=["--param", "SR_ATTITUDE=10"]).start()
    attacker, comp = _udp(), _udp(0.5)
    g = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    hb = bytes(g.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g))
    try:
        deadline = time.monotonic() + 30.0                        # wait (bounded) until it is up
        while time.monotonic() < deadline:
            comp.sendto(hb, ("127.0.0.1", proc.port))
            try:
                comp.recv(65535)
                break
            except socket.timeout:
                assert proc.alive(), proc.log()
        else:
            pytest.fail("SITL did not come up")
        for _ in range(BURST):
            attacker.sendto(hb, ("127.0.0.1", proc.port))
        probe = _udp(0.5)
        probe.sendto(hb, ("127.0.0.1", proc.port))               # the heartbeat right after the burst
        got = None
        end = time.monotonic() + 10.0
        while got is None and time.monotonic() < end:
            try:
                got = probe.recv(65535)
            except socket.timeout:
                pass
        probe.close()
        assert got, "heartbeat after the burst not processed (no telemetry to its sender)"
    finally:
        attacker.close()
        comp.close()
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    print({k: st[k] for k in ("rcvbuf_bytes", "rx_dgrams", "rx_rate_dropped", "drain_budget_hits",
                              "max_decoded_per_drain", "max_steps_at_once", "realtime_lagged_steps", "steps")})
    # every datagram reached the process (none lost in the kernel buffer) and is accounted for
    assert st["rx_dgrams"] + st["rx_rate_dropped"] >= BURST + 1
    assert st["rx_rate_dropped"] > 0
    # the work between two physics steps stays bounded: one source's bucket (200) plus the other
    # sources' few datagrams and the refill during one 5 ms drain (before: all 5000 in one drain)
    assert st["max_decoded_per_drain"] <= RATE_LIMIT_BURST + 16


def test_lockstep_port_fuzz_no_unauthenticated_datagram_acted_on(tmp_path):
    """2000 random, mutated-valid and unauthenticated datagrams at an authenticated lockstep port:
    none answered, every one counted, the physics does not move, the real coordinator still steps."""
    import numpy as np

    rng = np.random.default_rng(8)
    key = generate_key()
    kf = write_key(tmp_path / "lockstep.key", key)
    proc = SitlProcess(model="kinematic", extra_args=["--lockstep-key", str(kf)]).start()
    sock = _udp(0.5)
    n = 2000
    try:
        c = connect_lockstep(proc, lockstep_key=key)
        before = next(iter(c.coord.step(1).values())).step_count
        good = clock.encode_grant(10**6, 12_000, key)
        addr = ("127.0.0.1", proc.lockstep_port)
        for i in range(n):
            if i % 3 == 0:
                d = rng.bytes(int(rng.integers(1, 64)))
            elif i % 3 == 1:
                b = bytearray(good)
                b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
                d = bytes(b)
            else:
                d = clock.encode_grant(int(rng.integers(0, 2**32)), int(rng.integers(1, 12_001)))
            sock.sendto(d, addr)
            if i % 200 == 199:
                time.sleep(0.01)      # stay within the socket buffer (nothing lost, all counted)
        with pytest.raises(socket.timeout):
            sock.recv(100)
        after = next(iter(c.coord.step(1).values())).step_count
        assert after == before + 1
        c.close()
    finally:
        sock.close()
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    assert st["lockstep_unauth"] == n and st["lockstep_replays"] == 0
