"""Lockstep protocol and clocks (real UDP on 127.0.0.1, in-process participants)."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from sitl import clock


def test_codec_roundtrip_and_garbage(rng):
    g = clock.decode(clock.encode_grant(7, 12))
    assert g == clock.Grant(7, 12)
    d = clock.decode(clock.encode_done(7, 1234, 10_283_333))
    assert d == clock.Done(7, 1234, 10_283_333)
    for _ in range(2000):
        assert clock.decode(rng.bytes(int(rng.integers(0, 40)))) is None
    bad = bytearray(clock.encode_grant(1, 5))
    bad[4] = 9  # version
    assert clock.decode(bytes(bad)) is None
    with pytest.raises(ValueError):
        clock.encode_grant(1, 0)


def test_tracker_dedups_resends():
    t = clock.GrantTracker()
    assert t.accept(clock.Grant(1, 10)) == 10
    assert t.accept(clock.Grant(1, 10)) == 0 and t.duplicates == 1
    assert t.accept(clock.Grant(2, 3)) == 3
    assert t.accept(clock.Grant(1, 4)) == 4  # a restarted coordinator


class _Participant(threading.Thread):
    """Minimal in-process participant: counts steps, can drop the first k grants."""

    def __init__(self, drop_first: int = 0, silent: bool = False):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.addr = self.sock.getsockname()
        self.tracker = clock.GrantTracker()
        self.steps = 0
        self.drop_first = drop_first
        self.silent = silent
        self.running = True

    def run(self):
        while self.running:
            try:
                data, addr = self.sock.recvfrom(100)
            except socket.timeout:
                continue
            if self.drop_first > 0:
                self.drop_first -= 1
                continue
            g = clock.decode(data)
            self.steps += self.tracker.accept(g)
            if not self.silent:
                self.sock.sendto(clock.encode_done(g.seq, self.steps, self.steps * 1000), addr)

    def stop(self):
        self.running = False
        self.join(2)
        self.sock.close()


def test_coordinator_waits_for_all_and_survives_loss():
    parts = [_Participant(), _Participant(drop_first=2), _Participant()]
    for p in parts:
        p.start()
    try:
        with clock.LockstepCoordinator([p.addr for p in parts], timeout_s=5.0, resend_s=0.02) as c:
            for _ in range(20):
                done = c.step(3)
            assert all(p.steps == 60 for p in parts)  # loss cost resends, never a double step
            assert c.resends >= 1
            assert {d.step_count for d in done.values()} == {60}
    finally:
        for p in parts:
            p.stop()


def test_coordinator_timeout_names_the_silent_participant():
    ok, silent = _Participant(), _Participant(silent=True)
    ok.start()
    silent.start()
    try:
        with clock.LockstepCoordinator([ok.addr, silent.addr], timeout_s=0.3, resend_s=0.05) as c:
            t0 = time.monotonic()
            with pytest.raises(clock.LockstepTimeout, match=str(silent.addr[1])):
                c.step(1)
            assert time.monotonic() - t0 < 3.0  # bounded wait
    finally:
        ok.stop()
        silent.stop()


def test_realtime_clock_speed_and_catchup():
    c = clock.RealtimeClock(0.01, speed=4.0, max_catchup_steps=50, now_s=0.0)
    assert c.steps_due(0.25) == 50  # 1 s of sim due at 4x after 0.25 s, capped at 50
    c.advance(50)
    assert c.lagged_steps == 50
    assert c.steps_due(0.25) == 0
    assert c.steps_due(0.26) == 4
