"""Mesh payload codec: round trips of every kind, garbage rejected with a named reason, key checks."""

import numpy as np
import pytest

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.records import FormationTargets, ObstacleEstimate, RangeDopplerReport

K = Keys("m1")


def _report(rng, uid):
    return RangeDopplerReport(uav_id=uid, time_s=3.0, range_m=float(rng.uniform(10, 300)),
                              range_rate_mps=float(rng.normal()), range_var_m2=1e-3, range_rate_var_m2ps2=2e-3,
                              snr_db=20.0, sensor_position_enu_m=rng.normal(size=3),
                              sensor_velocity_enu_mps=rng.normal(size=3))


def messages(rng):
    cov = rng.normal(size=(6, 6))
    est = ObstacleEstimate(time_s=2.0, position_enu_m=rng.normal(size=3), velocity_enu_mps=rng.normal(size=3),
                           covariance=cov @ cov.T, status="predicted", method="twls", n_sensors=5)
    ft = FormationTargets(time_s=4.0, uav_ids=(1, 2, 3), targets_enu_m=rng.normal(size=(3, 3)),
                          angles_rad=rng.normal(size=3), leader_position_enu_m=rng.normal(size=3),
                          leader_velocity_enu_mps=rng.normal(size=3), radius_m=20.0, reason="vfeo")
    ch = (rng.normal(size=(2, 40, 128)) + 1j * rng.normal(size=(2, 40, 128))).astype(np.complex64)
    return [
        codec.StateMsg(3, 7, 0.7, rng.normal(size=3), rng.normal(size=3), 0.1, -0.2, 1.5, 25.0),
        codec.ReportsMsg(2, 10, 1.0, (0, 1), (_report(rng, 2), _report(rng, 2))),
        codec.ReportsMsg(2, 10, 1.0),
        codec.EchoMsg(4, 10, 1.0, (0, 3), ch),
        codec.VftsMsg(1, 10, ft, True, 0.8, 0.3, codec.SLOT_PLAN),
        codec.ObstaclesMsg(1, 10, 2.0, (codec.TrackMsg(1, est, 1.0),)),
        codec.TickMsg(11, 1.1, 12),
        codec.DoneMsg("world", 1, 11, 1.1),
    ]


def _equal(a, b):
    if hasattr(a, "__dataclass_fields__"):
        assert type(a) is type(b)
        for f in a.__dataclass_fields__:
            _equal(getattr(a, f), getattr(b, f))
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _equal(x, y)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b)
    else:
        assert a == b, (a, b)


def test_every_kind_round_trips_exactly(rng):
    for m in messages(rng):
        data = codec.encode(m)
        _equal(m, codec.decode(data))


def test_echo_payload_size_is_the_complex64_matrix(rng):
    m = messages(rng)[3]
    assert len(codec.encode(m)) == codec.HEADER.size + 6 + 2 * 2 + 8 * 2 * 40 * 128


@pytest.mark.parametrize("mutate, reason", [
    (lambda b: b[:10], "shorter"),
    (lambda b: b"XXXX" + b[4:], "magic"),
    (lambda b: b[:4] + bytes([9]) + b[5:], "version"),
    (lambda b: b[:5] + bytes([99]) + b[6:], "kind"),
    (lambda b: b + b"\0", "bytes, expected"),
    (lambda b: b[:-1], "bytes, expected|missing"),
])
def test_garbage_is_rejected_with_a_reason(rng, mutate, reason):
    for m in messages(rng):
        with pytest.raises(codec.CodecError, match=reason):
            codec.decode(mutate(codec.encode(m)))


def test_non_finite_and_out_of_bounds_rejected(rng):
    m = messages(rng)[0]
    bad = codec.StateMsg(3, 7, 0.7, np.array([np.nan, 0, 0]), np.zeros(3))
    with pytest.raises(codec.CodecError, match="non-finite"):
        codec.decode(codec.encode(bad))
    big = codec.StateMsg(3, 7, 0.7, np.array([1e9, 0, 0]), np.zeros(3))
    with pytest.raises(codec.CodecError, match="beyond"):
        codec.decode(codec.encode(big))
    # echo claiming a huge shape
    data = bytearray(codec.encode(messages(rng)[3]))
    data[codec.HEADER.size + 2:codec.HEADER.size + 4] = (60000).to_bytes(2, "little")
    with pytest.raises(codec.CodecError, match="out of bounds"):
        codec.decode(bytes(data))
    # negative variance in a report
    r = codec.encode(messages(rng)[1])
    arr = bytearray(r)
    off = codec.HEADER.size + 1 + 2 + 8 * 2    # index, range, rate -> range variance
    arr[off:off + 8] = np.float64(-1.0).tobytes()
    with pytest.raises(codec.CodecError, match="variance"):
        codec.decode(bytes(arr))
    assert m.uav_id == 3


def test_random_bytes_never_raise_anything_but_codec_error(rng):
    for n in range(2000):
        data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8))
        if n % 2:
            data = codec.MAGIC + bytes([1, int(rng.integers(1, 8))]) + data
        try:
            codec.decode(data)
        except codec.CodecError:
            pass


def test_key_kind_and_sender_must_match(rng):
    st = codec.encode(messages(rng)[0])            # state of UAV 3
    assert isinstance(codec.decode_for_key(K, K.state(3), st), codec.StateMsg)
    with pytest.raises(codec.CodecError, match="sender"):
        codec.decode_for_key(K, K.state(4), st)
    with pytest.raises(codec.CodecError, match="carries"):
        codec.decode_for_key(K, K.report(3), st)
    with pytest.raises(ValueError, match="not under"):
        codec.decode_for_key(K, "skyweave/other/uav/3/state", st)


def test_keys_scheme_and_validation():
    assert K.state(2) == "skyweave/m1/uav/2/state"
    assert K.echo("*") == "skyweave/m1/world/echo/*"
    assert K.alive("companion", 5) == "skyweave/m1/alive/companion/5"
    assert K.parse("skyweave/m1/world/echo/7") == ("echo", 7)
    assert K.parse("skyweave/m1/muav/done") == ("done", 0)
    for bad in ("a/b", "", "x" * 65, "sp ace"):
        with pytest.raises(ValueError, match="mission name"):
            Keys(bad)
    for bad in (0, 70000, 1.5, True):
        with pytest.raises(ValueError, match="uav id"):
            K.state(bad)
