"""Issue 14 mesh kinds: DETECTIONS (a companion's unlabelled list to the MUAV) and the scene ECHO
(one summed channel, no labels): exact round trips, the sender refuses what receivers reject,
malformed payloads rejected with a named reason and counted as drops, key checks."""

import struct

import numpy as np
import pytest

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.tracking.records import DetectionList
from companion.tracking.wire import encode_detections

K = Keys("m1")


def _list(rng, uid=3, k=4, t=2.0):
    return DetectionList(uid, t, rng.normal(size=3) * 100, rng.normal(size=3) * 25, rng.uniform(5, 600, k),
                         rng.normal(size=k) * 20, rng.uniform(1e-6, 1e-3, k), rng.uniform(1e-6, 1e-3, k),
                         rng.uniform(-10, 40, k), rng.random(k) < 0.3)


def _msg(rng, uid=3, k=4, cycle=4, t=2.0):
    return codec.DetectionsMsg(uid, cycle, t, _list(rng, uid, k, t))


def _same(a: codec.DetectionsMsg, b: codec.DetectionsMsg) -> None:
    assert (a.uav_id, a.cycle, a.time_s) == (b.uav_id, b.cycle, b.time_s)
    for f in ("uav_id", "time_s"):
        assert getattr(a.detections, f) == getattr(b.detections, f)
    for f in ("sensor_position_enu_m", "sensor_velocity_enu_mps", "range_m", "range_rate_mps", "range_var_m2",
              "range_rate_var_m2ps2", "snr_db", "possibly_aliased"):
        x, y = getattr(a.detections, f), getattr(b.detections, f)
        assert x.dtype == y.dtype and np.array_equal(x, y), f


@pytest.mark.parametrize("k", [0, 1, 7, 256])
def test_detections_round_trip_bit_exact(k):
    rng = np.random.default_rng(k)
    m = _msg(rng, k=k)
    data = codec.encode(m)
    assert len(data) == codec.HEADER.size + 60 + 41 * k
    h = codec.read_header(data)
    assert (h.kind, h.inbox_kind, h.sender_id, h.cycle) == (codec.KIND_DETECTIONS, "detections", 3, 4)
    _same(m, codec.decode(data))
    _same(m, codec.decode_for_key(K, K.detections(3), data))


def test_detections_sender_refuses_what_receivers_reject():
    rng = np.random.default_rng(1)
    with pytest.raises(codec.CodecError, match="detections.detections.uav_id"):
        codec.encode(codec.DetectionsMsg(2, 4, 2.0, _list(rng, uid=3)))          # speaks for another UAV
    with pytest.raises(codec.CodecError, match="detections.detections.time_s"):
        codec.encode(codec.DetectionsMsg(3, 4, 2.5, _list(rng, t=2.0)))
    with pytest.raises(codec.CodecError, match="detections.detections: 257"):
        codec.encode(_msg(rng, k=257))
    d = _list(rng)
    big = DetectionList(3, 2.0, d.sensor_position_enu_m * 1e6, d.sensor_velocity_enu_mps, d.range_m,
                        d.range_rate_mps, d.range_var_m2, d.range_rate_var_m2ps2, d.snr_db, d.possibly_aliased)
    with pytest.raises(codec.CodecError, match="sensor_position_enu_m: value .* beyond"):
        codec.encode(codec.DetectionsMsg(3, 4, 2.0, big))


def _body(rng, k=3):
    return encode_detections(_list(rng, k=k))


def _head(sub=0, sender=3, t=2.0):
    return struct.pack("<4sBBBHId", codec.MAGIC, codec.VERSION, codec.KIND_DETECTIONS, sub, sender, 4, t)


@pytest.mark.parametrize("forge, reason", [
    (lambda b: b[:-1], "detections: .* bytes for K"),                                    # truncated row
    (lambda b: b + b"\0", "detections: .* bytes for K"),                                 # trailing garbage
    (lambda b: b[:20], "shorter than the header"),                                       # no list head
    (lambda b: b[:10] + struct.pack("<H", 300) + b[12:], "K = 300 > 256"),             # count beyond bound
    (lambda b: b[:60] + struct.pack("<d", -1.0) + b[68:], "ranges must be >= 0"),      # negative range
    (lambda b: b[:60 + 16] + struct.pack("<d", 0.0) + b[60 + 24:], "variances > 0"),  # zero variance
    (lambda b: b[:60] + struct.pack("<d", float("nan")) + b[68:], "must be finite"),   # NaN range
    (lambda b: b[:60 + 40] + b"\x02" + b[60 + 41:], "aliased flag"),                   # flag not 0/1
    (lambda b: struct.pack("<H", 4) + b[2:], "uav_id: 4 is not the message's uav_id 3"),  # body speaks for UAV 4
    (lambda b: b[:2] + struct.pack("<d", 9.0) + b[10:], "time_s: 9.0 is not the message's time"),
])
def test_malformed_detection_payloads_are_rejected_with_a_reason(forge, reason):
    data = _head() + forge(_body(np.random.default_rng(5)))
    with pytest.raises(codec.CodecError, match=reason):
        codec.decode(data)


def test_detections_header_sub_and_key_checks():
    rng = np.random.default_rng(2)
    with pytest.raises(codec.CodecError, match="detections.sub"):
        codec.decode(_head(sub=1) + _body(rng))
    data = codec.encode(_msg(rng))
    with pytest.raises(codec.CodecError, match="is UAV 4"):
        codec.decode_for_key(K, K.detections(4), data)
    with pytest.raises(codec.CodecError, match="carries 'report'"):
        codec.decode_for_key(K, K.report(3), data)
    assert K.parse(K.detections(17)) == ("detections", 17)


def test_garbage_detections_are_dropped_and_counted():
    rng = np.random.default_rng(3)
    ctr = codec.DropCounter()
    good = codec.encode(_msg(rng))
    for i in range(300):
        b = bytearray(good)
        b[codec.HEADER.size + int(rng.integers(0, len(b) - codec.HEADER.size))] ^= int(rng.integers(1, 256))
        if i % 3 == 0:
            b = b[:int(rng.integers(0, len(b)))]
        ctr.received += 1
        try:
            codec.decode_for_key(K, K.detections(3), bytes(b))
        except codec.CodecError as exc:       # only ever a CodecError
            ctr.drop(str(exc))
    assert ctr.received == 300 and ctr.dropped >= 100          # truncations and flipped framing bytes at least
    assert all(r.startswith(("detections", "payload", "bad magic", "unsupported")) or "bytes" in r
               for r in ctr.reasons), ctr.reasons


def test_scene_echo_round_trip_and_checks():
    rng = np.random.default_rng(4)
    ch = (rng.normal(size=(1, 40, 128)) + 1j * rng.normal(size=(1, 40, 128))).astype(np.complex64)
    m = codec.EchoMsg(2, 6, 3.0, (), ch, scene=True)
    data = codec.encode(m)
    assert codec.read_header(data).sub == codec.ECHO_SUB_SCENE
    assert len(data) == codec.HEADER.size + 6 + 8 * 40 * 128           # no index bytes
    back = codec.decode_for_key(K, K.echo(2), data)
    assert back.scene and back.obstacle_indices == () and np.array_equal(back.channels, ch)
    # a labelled echo is unchanged (sub 0)
    lab = codec.decode(codec.encode(codec.EchoMsg(2, 6, 3.0, (5,), ch)))
    assert not lab.scene and lab.obstacle_indices == (5,)
    with pytest.raises(codec.CodecError, match="scene echo is ONE channel"):
        codec.encode(codec.EchoMsg(2, 6, 3.0, (0,), ch, scene=True))           # labels on a scene
    with pytest.raises(codec.CodecError, match="scene echo is ONE channel"):
        codec.encode(codec.EchoMsg(2, 6, 3.0, (), np.concatenate([ch, ch]), scene=True))
    bad = bytearray(data)
    bad[codec.SUB_OFFSET] = 2
    with pytest.raises(codec.CodecError, match="echo.sub"):
        codec.decode(bytes(bad))
    with pytest.raises(codec.CodecError, match="echo"):                     # a scene sub on a 2-channel body
        two = bytearray(codec.encode(codec.EchoMsg(2, 6, 3.0, (0, 1), np.concatenate([ch, ch]))))
        two[codec.SUB_OFFSET] = codec.ECHO_SUB_SCENE
        codec.decode(bytes(two))


def _x(rng, scale=1.0):
    u = rng.random()
    if u < 0.02:
        return float(rng.choice([np.nan, np.inf, -np.inf]))
    if u < 0.06:
        return float(rng.choice([-1, 1]) * 10 ** rng.uniform(6.9, 8))
    return float(rng.normal() * scale)


def test_whatever_encode_accepts_decode_accepts_for_detections():
    rng = np.random.default_rng(1407)
    accepted = refused = unbuildable = 0
    for _ in range(1500):
        k = int(rng.integers(0, 6))
        uid = int(rng.integers(1, 6))
        try:
            d = DetectionList(uid if rng.random() > 0.03 else uid + 1, 2.0, [_x(rng, 100) for _ in range(3)],
                              [_x(rng, 30) for _ in range(3)], [abs(_x(rng, 300)) for _ in range(k)],
                              [_x(rng, 20) for _ in range(k)], [abs(_x(rng, 1e-3)) + 1e-12 for _ in range(k)],
                              [abs(_x(rng, 1e-3)) + 1e-12 for _ in range(k)], [_x(rng, 20) for _ in range(k)],
                              rng.random(k) < 0.5)
        except ValueError:                 # the record's own checks (non-finite values)
            unbuildable += 1
            continue
        try:
            data = codec.encode(codec.DetectionsMsg(uid, 4, 2.0, d))
        except codec.CodecError:
            refused += 1
            continue
        back = codec.decode(data)
        assert codec.encode(back) == data
        accepted += 1
    assert accepted > 400 and refused > 300 and unbuildable > 300, (accepted, refused, unbuildable)   # both sides exercised
