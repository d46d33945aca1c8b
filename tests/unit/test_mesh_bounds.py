"""Issue 11 item 3: the codec's encode checks the same bounds as its decode (companion.mesh.bounds).

* every field of every message type, set outside its bound, raises at ENCODE with the field's name;
* a property test over random messages (fixed seed) whose values straddle the bounds: whatever
  encode accepts, decode accepts (and gives back the same message).
"""

import copy
import dataclasses

import numpy as np
import pytest

from companion.mesh import bounds, codec
from companion.records import FormationTargets, ObstacleEstimate, RangeDopplerReport
from companion.tracking.records import DetectionList

SEED = 1107


def _report(uid=2, **kw):
    d = dict(uav_id=uid, time_s=3.0, range_m=120.0, range_rate_mps=-3.0, range_var_m2=1e-3,
             range_rate_var_m2ps2=2e-3, snr_db=20.0, sensor_position_enu_m=np.zeros(3),
             sensor_velocity_enu_mps=np.ones(3), estimator="refined")
    d.update(kw)
    return RangeDopplerReport(**d)


def _track(i=1):
    est = ObstacleEstimate(time_s=2.0, position_enu_m=np.ones(3), velocity_enu_mps=np.zeros(3),
                           covariance=np.eye(6), status="predicted", method="twls", n_sensors=5)
    return codec.TrackMsg(i, est, 1.0)


def _targets(p=3):
    return FormationTargets(time_s=4.0, uav_ids=tuple(range(1, p + 1)), targets_enu_m=np.zeros((p, 3)),
                            angles_rad=np.zeros(p), leader_position_enu_m=np.zeros(3),
                            leader_velocity_enu_mps=np.ones(3), radius_m=20.0, reason="nominal")


SAMPLES = {
    "state": codec.StateMsg(3, 7, 0.7, np.zeros(3), np.ones(3), 0.1, -0.2, 1.5, 25.0),
    "reports": codec.ReportsMsg(2, 10, 1.0, (0, 1), (_report(), _report())),
    "echo": codec.EchoMsg(4, 10, 1.0, (0, 3), np.ones((2, 4, 8), np.complex64)),
    "vfts": codec.VftsMsg(1, 10, _targets(), True, 0.8, 0.3, codec.SLOT_PLAN),
    "obstacles": codec.ObstaclesMsg(1, 10, 2.0, (_track(),)),
    "tick": codec.TickMsg(11, 1.1, 12),
    "done": codec.DoneMsg("world", 1, 11, 1.1),
    "detections": codec.DetectionsMsg(3, 10, 1.0, DetectionList(3, 1.0, np.zeros(3), np.ones(3), [120.0, 300.0],
                                                                [-3.0, 2.0], [1e-3, 1e-3], [2e-3, 2e-3],
                                                                [20.0, 10.0], [False, True])),
}

# (message, field path, a value outside the bound). Paths: attribute names, "[0]" for the first item.
BAD = [
    ("state", "uav_id", 0), ("state", "cycle", 2**32), ("state", "time_s", np.nan),
    ("state", "position_enu_m", np.array([1e8, 0.0, 0.0])), ("state", "velocity_enu_mps", np.array([np.nan, 0, 0])),
    ("state", "roll_rad", np.inf), ("state", "pitch_rad", 1e8), ("state", "yaw_rad", np.nan),
    ("state", "airspeed_mps", -1e8), ("state", "authority", "rogue"),
    ("reports", "uav_id", 70000), ("reports", "cycle", -1), ("reports", "time_s", 1e10),
    ("reports", "obstacle_indices", (70000, 1)), ("reports", "reports", tuple(_report() for _ in range(9))),
    ("reports", "reports[0].uav_id", 5), ("reports", "reports[0].time_s", 1e8),
    ("reports", "reports[0].range_m", -1.0), ("reports", "reports[0].range_rate_mps", np.nan),
    ("reports", "reports[0].range_var_m2", 0.0), ("reports", "reports[0].range_rate_var_m2ps2", -1.0),
    ("reports", "reports[0].snr_db", np.inf), ("reports", "reports[0].sensor_position_enu_m", np.array([1e8, 0, 0])),
    ("reports", "reports[0].sensor_velocity_enu_mps", np.array([0, np.nan, 0])),
    ("reports", "reports[0].estimator", "a\tb"),
    ("echo", "uav_id", 0), ("echo", "cycle", -1), ("echo", "time_s", np.nan), ("echo", "obstacle_indices", (70000, 3)),
    ("echo", "channels", np.full((2, 4, 8), 1e39, np.complex128)), ("echo", "scene", 2),
    ("detections", "uav_id", 0), ("detections", "cycle", -1), ("detections", "time_s", np.nan),
    ("detections", "detections.uav_id", 4), ("detections", "detections.time_s", 1e8),
    ("detections", "detections.sensor_position_enu_m", np.array([1e8, 0, 0])),
    ("detections", "detections.sensor_velocity_enu_mps", np.array([0, np.nan, 0])),
    ("detections", "detections.range_m", np.array([-1.0, 3.0])),
    ("detections", "detections.range_rate_mps", np.array([np.inf, 0.0])),
    ("detections", "detections.range_var_m2", np.array([0.0, 1.0])),
    ("detections", "detections.range_rate_var_m2ps2", np.array([1.0, -1.0])),
    ("detections", "detections.snr_db", np.array([np.nan, 1.0])),
    ("detections", "detections.possibly_aliased", np.array([0, 2])),
    ("vfts", "sender_id", 70000), ("vfts", "cycle", -1), ("vfts", "slot", 3), ("vfts", "vfeo_triggered", 2),
    ("vfts", "targets.time_s", 1e8), ("vfts", "targets.uav_ids", (1, 2, 0)),
    ("vfts", "targets.targets_enu_m", np.full((3, 3), 1e8)), ("vfts", "targets.angles_rad", np.full(3, np.nan)),
    ("vfts", "targets.leader_position_enu_m", np.array([1e8, 0, 0])),
    ("vfts", "targets.leader_velocity_enu_mps", np.array([np.inf, 0, 0])), ("vfts", "targets.radius_m", np.inf),
    ("vfts", "targets.reason", "\x01"),
    ("obstacles", "sender_id", -1), ("obstacles", "cycle", 2**32), ("obstacles", "time_s", np.nan),
    ("obstacles", "tracks", tuple(_track(i) for i in range(17))), ("obstacles", "tracks[0].index", 70000),
    ("obstacles", "tracks[0].last_fix_s", np.nan), ("obstacles", "tracks[0].estimate.time_s", 1e8),
    ("obstacles", "tracks[0].estimate.position_enu_m", np.array([1e8, 0, 0])),
    ("obstacles", "tracks[0].estimate.velocity_enu_mps", np.array([np.nan, 0, 0])),
    ("obstacles", "tracks[0].estimate.covariance", 3e7 * np.eye(6)),     # the 7-UAV deadlock (issue 11)
    ("obstacles", "tracks[0].estimate.status", "lost"), ("obstacles", "tracks[0].estimate.method", "\n"),
    ("obstacles", "tracks[0].estimate.n_sensors", 70000),
    ("tick", "cycle", -1), ("tick", "time_s", np.nan), ("tick", "n_steps", bounds.MAX_TICK_STEPS + 1),
    ("done", "role", "pilot"), ("done", "sender_id", 70000), ("done", "cycle", -1), ("done", "time_s", np.inf),
    ("done", "sent_kinds", ("vfts0", "bogus")),
]
#: Fields with no bound, and why: diagnostics nothing computes with (inf when the FIM is singular).
UNBOUNDED = {("vfts", "predicted_eps_p_m"), ("vfts", "vfeo_eps_p_m")}


def _with(obj, path: str, value):
    """A copy of ``obj`` with the field at ``path`` set to ``value`` (bypassing the records' checks)."""
    head, _, rest = path.partition(".")
    name, idx = (head[:-3], int(head[-2])) if head.endswith("]") else (head, None)
    out = copy.copy(obj)
    if not rest and idx is None:
        object.__setattr__(out, name, value)
        return out
    cur = getattr(obj, name)
    if idx is not None:
        items = list(cur)
        items[idx] = _with(items[idx], rest, value) if rest else value
        object.__setattr__(out, name, tuple(items))
    else:
        object.__setattr__(out, name, _with(cur, rest, value))
    return out


def _leaves(msg, prefix=""):
    """Every leaf field path of a message (dataclass records and the first item of tuples of them)."""
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        p = f"{prefix}{f.name}"
        yield p
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, p + ".")
        elif isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            yield from _leaves(v[0], p + "[0].")


def test_every_field_of_every_type_is_covered():
    for name, msg in SAMPLES.items():
        covered = {p for n, p, _ in BAD if n == name} | {p for n, p in UNBOUNDED if n == name}
        # a record-valued field is covered by its leaves; every leaf needs its own bad value
        leaves = {p for p in _leaves(msg) if not dataclasses.is_dataclass(_get(msg, p))}
        assert leaves <= covered, (name, sorted(leaves - covered))


def _get(obj, path):
    for part in path.split("."):
        if part.endswith("]"):
            obj = getattr(obj, part[:-3])[int(part[-2])]
        else:
            obj = getattr(obj, part)
    return obj


def test_samples_are_valid():
    for msg in SAMPLES.values():
        assert type(codec.decode(codec.encode(msg))) is type(msg)


@pytest.mark.parametrize("name, path, value", BAD, ids=[f"{n}.{p}" for n, p, _ in BAD])
def test_out_of_bound_field_raises_at_encode_with_its_name(name, path, value):
    bad = _with(SAMPLES[name], path, value)
    with pytest.raises(codec.CodecError) as err:
        codec.encode(bad)
    field = path.split("[")[0] if path in ("reports", "tracks") else path
    assert str(err.value).startswith(f"{name}.{field}"), str(err.value)


def test_the_receiver_rejects_the_deadlock_covariance_too():
    """The bound the 7-UAV deadlock tripped: the receiver's decode rejects it by the same check."""
    good = codec.encode(SAMPLES["obstacles"])
    off = codec.HEADER.size + 1 + 2 + 8 + 48           # count, index, time, state6 -> covariance[0, 0]
    b = bytearray(good)
    b[off:off + 8] = np.float64(3e7).tobytes()
    with pytest.raises(codec.CodecError, match=r"obstacles\.tracks\[0\]\.estimate\.covariance"):
        codec.decode(bytes(b))


# ------------------------------------------------------------------ property: encode-accepted => decode-accepted
def _x(rng, scale=1.0):
    """A float that straddles the bounds: mostly valid, sometimes beyond 1e7, NaN or inf."""
    u = rng.random()
    if u < 0.03:
        return float(rng.choice([np.nan, np.inf, -np.inf]))
    if u < 0.08:
        return float(rng.choice([-1, 1]) * 10 ** rng.uniform(6.9, 8))
    if u < 0.1:
        return float(rng.choice([-1, 1]) * bounds.MAX_ABS_VALUE)
    return float(rng.normal() * scale)


def _v3(rng):
    return np.array([_x(rng, 100) for _ in range(3)])


def _txt(rng):
    alphabet = "abcXYZ-_ 09" + "\x00\t\u00e9\u2603"
    return "".join(rng.choice(list(alphabet)) for _ in range(int(rng.integers(0, 24))))


def _int(rng, lo, hi, over=2):
    return int(rng.integers(lo - (1 if rng.random() < 0.05 else 0), hi + (over if rng.random() < 0.05 else 1)))


def _random_message(rng):
    kind = rng.integers(7)
    cyc = _int(rng, 0, 2**32 - 1)
    t = _x(rng, 100)
    if kind == 0:
        return codec.StateMsg(_int(rng, 1, 65535), cyc, t, _v3(rng), _v3(rng), _x(rng), _x(rng), _x(rng), _x(rng, 30))
    if kind == 1:
        uid = _int(rng, 1, 65535)
        n = _int(rng, 0, bounds.MAX_REPORTS)
        reps = tuple(_report(uid if rng.random() > 0.03 else uid + 1, time_s=_x(rng), range_m=abs(_x(rng, 300)),
                             range_rate_mps=_x(rng), range_var_m2=abs(_x(rng)) + 1e-9,
                             range_rate_var_m2ps2=abs(_x(rng)) + 1e-9, snr_db=_x(rng, 20),
                             sensor_position_enu_m=_v3(rng), sensor_velocity_enu_mps=_v3(rng),
                             estimator=_txt(rng)) for _ in range(n))
        return codec.ReportsMsg(uid, cyc, t, tuple(_int(rng, 0, 65535) for _ in range(n)), reps)
    if kind == 2:
        k = _int(rng, 0, bounds.MAX_ECHO_CHANNELS)
        ch = (rng.normal(size=(k, int(rng.integers(1, 5)), int(rng.integers(1, 9))))
              * (1e39 if rng.random() < 0.05 else 1.0))
        return codec.EchoMsg(_int(rng, 1, 65535), cyc, t, tuple(_int(rng, 0, 65535) for _ in range(k)), ch)
    if kind == 3:
        p = _int(rng, 1, 6)
        ids = tuple(int(i) for i in rng.choice(np.arange(1, 9), size=p, replace=False)) if p <= 8 else (1,)
        ft = FormationTargets(time_s=abs(_x(rng, 100)), uav_ids=ids, targets_enu_m=rng.normal(size=(p, 3)) * 100,
                              angles_rad=rng.normal(size=p), leader_position_enu_m=_v3(rng),
                              leader_velocity_enu_mps=_v3(rng), radius_m=abs(_x(rng, 20)), reason=_txt(rng))
        return codec.VftsMsg(_int(rng, 0, 65535), cyc, ft, bool(rng.random() < 0.5), _x(rng), _x(rng),
                             _int(rng, 0, 2))
    if kind == 4:
        tracks = []
        for _ in range(_int(rng, 0, bounds.MAX_TRACKS)):
            a = rng.normal(size=(6, 6))
            cov = a @ a.T * (10 ** rng.uniform(0, 8))
            est = ObstacleEstimate(time_s=_x(rng, 100), position_enu_m=_v3(rng), velocity_enu_mps=_v3(rng),
                                   covariance=cov, status=str(rng.choice(bounds.TRACK_STATUSES)),
                                   method=_txt(rng), n_sensors=_int(rng, 0, 65535))
            tracks.append(codec.TrackMsg(_int(rng, 0, 65535), est, _x(rng, 100)))
        return codec.ObstaclesMsg(_int(rng, 0, 65535), cyc, t, tuple(tracks))
    if kind == 5:
        return codec.TickMsg(cyc, t, _int(rng, 0, bounds.MAX_TICK_STEPS))
    kinds = list(bounds.MANIFEST_KINDS) + (["bogus"] if rng.random() < 0.05 else [])
    sent = tuple(k for k in kinds if rng.random() < 0.4)
    return codec.DoneMsg(str(rng.choice(list(bounds.ROLE_CODES))), _int(rng, 0, 65535), cyc, t, sent)


def test_whatever_encode_accepts_decode_accepts():
    rng = np.random.default_rng(SEED)
    accepted, refused, unbuildable = 0, 0, 0
    for _ in range(3000):
        try:
            msg = _random_message(rng)
        except ValueError:          # the records' own checks refused it before the codec saw it
            unbuildable += 1
            continue
        try:
            data = codec.encode(msg)
        except codec.CodecError:
            refused += 1
            continue
        out = codec.decode(data)    # must not raise
        assert type(out) is type(msg)
        assert codec.encode(out) == data        # and it is the same message
        accepted += 1
    # both sides of the bounds were exercised
    assert accepted > 1500 and refused > 300, (accepted, refused, unbuildable)
