"""The fuzz generators (sitl.fuzz, companion.mesh.fuzz): deterministic by seed, every class made,
and what they make is really malformed for the decoders the processes use."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh

from companion.mesh import codec
from companion.mesh.fuzz import (MESH_CLASSES, expected_drops, fuzz_keys, matches, mesh_payloads,
                                 subscriptions)
from companion.mesh.keys import Keys
from sitl.fuzz import MAVLINK_CLASSES, mavlink_frames
from sitl.mavlink_surface import COUNTER_NAMES, FrameDecoder

K = Keys("fz")


def test_mavlink_frames_deterministic_every_class_and_frame_level_invalid_ones_never_decode():
    a = mavlink_frames(np.random.default_rng(5), 3000, 1)
    b = mavlink_frames(np.random.default_rng(5), 3000, 1)
    assert a == b and {k for k, _ in a} == set(MAVLINK_CLASSES)
    assert max(len(d) for _, d in a) <= 60_000
    counters = {k: 0 for k in COUNTER_NAMES}
    dec = FrameDecoder(counters)
    for kind, data in a:
        msgs = dec.decode_datagram(data)            # never raises
        if kind in ("truncated", "bad_crc", "wrong_length", "bad_flags", "unknown_msgid"):
            assert msgs == [], (kind, data.hex(), msgs)
        if kind == "nan_fields":
            assert len(msgs) == 1                    # well framed: refused by the handlers, not the parser
    with pytest.raises(ValueError):
        mavlink_frames(np.random.default_rng(0), -1)


def test_mesh_payloads_are_all_invalid_and_deterministic():
    ids = [1, 2]
    made = mesh_payloads(np.random.default_rng(3), 4000, K, ids)
    again = mesh_payloads(np.random.default_rng(3), 4000, K, ids)
    assert made.cases == again.cases and len(made.cases) == 4000
    assert {k for k, _, _ in made.cases} == set(MESH_CLASSES)
    assert made.codec_accepted == {}            # no mutation class slips through the codec
    for kind, key, data in made.cases:
        with pytest.raises(ValueError):
            codec.decode_for_key(K, key, data)
    # every case lands on at least one process's subscription
    subs = subscriptions(K, ids)
    assert all(any(matches(e, key) for exprs in subs.values() for e in exprs) for _, key, _ in made.cases)
    drops = expected_drops(made.cases, subs)
    state = sum(1 for _, key, _ in made.cases if matches(K.state("*"), key))
    assert drops["world"] == state + sum(1 for _, key, _ in made.cases if key == K.tick)


def test_key_matching_agrees_with_zenoh(rng):
    subs = [e for exprs in subscriptions(K, [1, 2]).values() for e in exprs] + ["skyweave/**", "a/*/c/**"]
    keys = fuzz_keys(K, [1, 2]) + [f"{K.base}/uav/abc/state", f"{K.base}/x/y/done", "a/b/c", "a/b/c/d/e", "a/c"]
    for e in subs:
        for k in keys:
            assert matches(e, k) == zenoh.KeyExpr(e).intersects(zenoh.KeyExpr(k)), (e, k)


def test_tick_steps_are_bounded_by_what_a_grant_can_hold():
    """A codec-valid TICK with 4e9 steps used to reach the companion, whose lockstep grant then
    raised (sitl.clock accepts at most MAX_STEPS_PER_GRANT): the companion exited. Now refused."""
    from sitl.clock import MAX_STEPS_PER_GRANT, encode_grant

    assert codec.MAX_TICK_STEPS == MAX_STEPS_PER_GRANT
    ok = codec.encode(codec.TickMsg(3, 1.5, codec.MAX_TICK_STEPS))
    assert codec.decode(ok).n_steps == codec.MAX_TICK_STEPS
    with pytest.raises(ValueError):
        encode_grant(1, MAX_STEPS_PER_GRANT + 1)
    with pytest.raises(codec.CodecError, match="steps"):
        codec.decode(codec.encode(codec.TickMsg(3, 1.5, 4_000_000_000)))
