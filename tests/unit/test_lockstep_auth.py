"""Authenticated lockstep (sitl/clock.py version 2, issue 13 row 8): pure encode/verify/track."""

from __future__ import annotations

import numpy as np
import pytest

from sitl import clock

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def test_authenticated_roundtrip_and_tag_length():
    g = clock.encode_grant(7, 12, KEY)
    assert len(g) == len(clock.encode_grant(7, 12)) + clock.TAG_LEN_BYTES
    assert clock.decode(g, KEY) == clock.Grant(7, 12)
    d = clock.encode_done(7, 1234, 10_283_333, KEY)
    assert clock.decode(d, KEY) == clock.Done(7, 1234, 10_283_333)


def test_forged_unauthenticated_wrong_key_and_tampered_refused():
    assert clock.decode(clock.encode_grant(7, 12000), KEY) is None           # version 1, no tag
    assert clock.decode(clock.encode_grant(7, 12000, OTHER), KEY) is None    # wrong key
    assert clock.decode(clock.encode_grant(7, 12000, KEY)) is None           # v2 needs the key
    good = bytearray(clock.encode_grant(7, 12, KEY))
    rng = np.random.default_rng(13)
    for _ in range(200):                                                     # any one flipped bit
        bad = bytearray(good)
        i = int(rng.integers(0, len(bad)))
        bad[i] ^= 1 << int(rng.integers(0, 8))
        assert clock.decode(bytes(bad), KEY) is None
    for _ in range(200):
        assert clock.decode(rng.bytes(int(rng.integers(0, 60))), KEY) is None
    with pytest.raises(ValueError):
        clock.encode_grant(1, 1, b"short")


def test_monotonic_tracker_refuses_replays_and_reacks_repeats():
    t = clock.GrantTracker(monotonic=True)
    assert t.accept(clock.Grant(1, 10)) == 10
    assert t.accept(clock.Grant(2, 10)) == 10
    assert t.accept(clock.Grant(2, 10)) == 0 and t.duplicates == 1     # resend: re-ack, no step
    assert t.accept(clock.Grant(1, 12000)) is None and t.replays == 1   # replay of an old grant
    assert t.accept(clock.Grant(3, 4)) == 4 and t.grants == 3
    assert clock.GrantTracker().accept(clock.Grant(1, 4)) == 4           # unauthenticated: unchanged


def test_source_rate_limiter_bucket():
    from sitl.rate_limit import SourceRateLimiter

    r = SourceRateLimiter(rate_per_s=100.0, burst=10.0, max_sources=2)
    assert sum(r.admit("a", 0.0) for _ in range(50)) == 10 and r.dropped == 40
    assert r.admit("b", 0.0)                                    # other sources are not affected
    assert sum(r.admit("a", 0.05) for _ in range(50)) == 5      # 0.05 s x 100/s refill
    r.admit("c", 1.0)                                            # a third source evicts the oldest
    assert len(r._buckets) == 2
