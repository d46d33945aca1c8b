"""Signing timestamps persisted across restarts (companion/signing_state.py, issue 13 row 14)."""

from __future__ import annotations

import os
import stat

import pytest

from companion.signing import SIGNING_TICKS_PER_S, SignatureGate, frame_signature, generate_key
from companion.signing_state import SigningStateFile, decode_state, state_path_for

T0 = 400_000_000_000  #: a signing timestamp (10 us ticks), about 2027


def _frame(key: bytes, ts: int, link_id: int = 1, body: bytes = b"\xfd\x09\x01\x00\x05\xff\xbe" + bytes(14)) -> bytes:
    """A fake signed frame: ``body`` + link id + timestamp + the real 6-byte signature."""
    head = bytes(body) + bytes([link_id]) + ts.to_bytes(6, "little")
    return head + frame_signature(key, head)


def test_restart_without_state_accepts_replay_with_state_refuses(tmp_path):
    key = generate_key()
    first, second = _frame(key, T0), _frame(key, T0 + 100)
    gate = SignatureGate(key, T0 - 50)
    assert gate.check(first, 255, 190) == "ok" and gate.check(second, 255, 190) == "ok"
    sf = SigningStateFile(state_path_for(tmp_path / "uav0.key"))
    sf.save(gate)
    assert stat.S_IMODE(os.stat(sf.path).st_mode) == 0o600
    assert not list(tmp_path.glob(".*.tmp"))                        # atomic: no temp file left
    # the restart, 11 s later: a fresh gate alone takes the captured frame (the row 14 bug) ...
    later = T0 + 11 * SIGNING_TICKS_PER_S
    assert SignatureGate(key, later).check(first, 255, 190) == "ok"
    # ... with the persisted state it is refused, from the same and from a "new" stream
    g2 = SignatureGate(key, later)
    SigningStateFile.restore(g2, sf.load())
    assert g2.check(first, 255, 190) == "replay"
    assert g2.check(_frame(key, T0, link_id=7), 255, 190) == "replay"   # older than the stored clock
    assert g2.check(_frame(key, later + 1), 255, 190) == "ok"          # the live stream goes on
    assert g2.timestamp >= later


def test_clock_starts_from_max_of_stored_and_now(tmp_path):
    key = generate_key()
    gate = SignatureGate(key, T0 + 10**9)
    sf = SigningStateFile(tmp_path / "s.state")
    sf.save(gate)
    g2 = SignatureGate(key, T0)                                      # wall clock went backwards
    sf.restore(g2, sf.load())
    assert g2.timestamp == T0 + 10**9


def test_missing_starts_empty_corrupt_refused(tmp_path):
    assert SigningStateFile(tmp_path / "none.state").load().timestamp == 0
    p = tmp_path / "bad.state"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="bad.state"):
        SigningStateFile(p).load()
    with pytest.raises(ValueError):
        decode_state('{"version": 1, "timestamp": -5, "streams": []}')


def test_maybe_save_is_rate_limited(tmp_path):
    gate = SignatureGate(generate_key(), T0)
    sf = SigningStateFile(tmp_path / "s.state", every_s=3600.0)
    for _ in range(100):
        sf.maybe_save(gate)
    assert sf.saves == 0 and not sf.path.exists()
    sf.every_s = 0.0
    sf.maybe_save(gate)
    assert sf.saves == 1 and sf.load().timestamp == T0


def test_running_saves_skip_fsync_exit_save_fsyncs_and_is_last(tmp_path, monkeypatch):
    """A running save is atomic but not fsynced (the loop thread never waits on the disk); the
    exit save fsyncs and is the last write (a later maybe_save writes nothing)."""
    gate = SignatureGate(generate_key(), T0)
    sf = SigningStateFile(tmp_path / "s.state", every_s=0.0)
    fsyncs = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (fsyncs.append(fd), real_fsync(fd))[1])
    for i in range(50):
        gate.timestamp = T0 + i
        sf.maybe_save(gate)
    assert sf.saves == 50 and fsyncs == [] and sf.load().timestamp == T0 + 49
    gate.timestamp = T0 + 1000
    sf.save(gate)                                                    # exit save: file + folder fsynced
    assert len(fsyncs) == 2
    assert sf.load().timestamp == T0 + 1000 and not list(tmp_path.glob(".*.tmp"))
    gate.timestamp = T0 + 2000
    sf.maybe_save(gate)                                              # after the exit save: nothing written
    assert sf.load().timestamp == T0 + 1000 and sf.saves == 51


def test_running_save_on_a_full_disk_is_counted_not_raised(tmp_path, monkeypatch):
    gate = SignatureGate(generate_key(), T0)
    sf = SigningStateFile(tmp_path / "s.state", every_s=0.0)

    def full(fd, data):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "write", full)
    sf.maybe_save(gate)
    assert sf.save_errors == 1 and sf.saves == 0 and not list(tmp_path.glob(".*.tmp"))


def test_running_saves_rewrite_one_page_in_place_and_long_states_go_atomic(tmp_path):
    """After the first (atomic) running save the file is one SLOT_BYTES page rewritten in place (same
    inode, loadable after every save); a state longer than a page takes the temp + rename path."""
    from companion.signing_state import SLOT_BYTES

    gate = SignatureGate(generate_key(), T0)
    gate.stream_timestamps[(1, 255, 190)] = T0
    sf = SigningStateFile(tmp_path / "s.state", every_s=0.0)
    sf.maybe_save(gate)
    ino = os.stat(sf.path).st_ino
    for i in range(1, 20):
        gate.timestamp = gate.stream_timestamps[(1, 255, 190)] = T0 + i
        sf.maybe_save(gate)
        assert sf.load().timestamp == T0 + i and sf.load().streams[(1, 255, 190)] == T0 + i
    assert os.stat(sf.path).st_ino == ino and os.path.getsize(sf.path) == SLOT_BYTES
    for k in range(300):                                             # ~300 streams: > one page
        gate.stream_timestamps[(k % 256, 1 + k // 256, 190)] = T0 + 10**6 + k
    sf.maybe_save(gate)
    assert os.path.getsize(sf.path) > SLOT_BYTES and os.stat(sf.path).st_ino != ino
    assert sf.load().timestamp == T0 + 19 and len(sf.load().streams) == 256    # MAX_STREAMS kept
