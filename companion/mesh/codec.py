"""Typed, versioned binary payloads of the Skyweave mesh (pure: no zenoh).

Why binary (``struct`` + numpy) and not JSON: the echo is a ``[K, 40, 128]
complex64`` channel matrix (40 kB per obstacle) that JSON would inflate ~5x and
parse ~100x slower; the small records (state, reports, VFTs, tracks) are fixed
layouts of float64 fields, so one ``struct`` format per kind gives exact
round trips (no float printing), constant sizes that are easy to bound, and
microsecond decoding on the 1 s / 0.1 s mission cycles. Every payload starts with
the same header::

    "SWMZ" u8 version u8 kind u16 sender_id u32 cycle f64 time_s     (20 bytes, little endian)

Validation on receipt (:func:`decode`): magic, version, kind, exact or bounded
size, finite numbers, counts within bounds, physical signs (variances > 0,
range >= 0), and (:func:`decode_for_key`) the kind and sender id matching the key.
Anything wrong raises :class:`CodecError` (a ``ValueError``) naming the problem;
:class:`DropCounter` turns that into a counted drop for callback threads.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from companion.mesh.keys import Keys, check_uav_id
from companion.records import FormationTargets, ObstacleEstimate, RangeDopplerReport

MAGIC: bytes = b"SWMZ"
VERSION: int = 1
HEADER = struct.Struct("<4sBBHId")

KIND_STATE, KIND_REPORTS, KIND_ECHO, KIND_VFTS, KIND_OBSTACLES, KIND_TICK, KIND_DONE = range(1, 8)
KIND_NAMES = {KIND_STATE: "state", KIND_REPORTS: "report", KIND_ECHO: "echo", KIND_VFTS: "vfts",
              KIND_OBSTACLES: "obstacle", KIND_TICK: "tick", KIND_DONE: "done"}

#: Bounds (a sender cannot make a receiver allocate more than this).
MAX_REPORTS: int = 8
MAX_ECHO_CHANNELS: int = 8
MAX_ECHO_SYMBOLS: int = 256
MAX_ECHO_SUBCARRIERS: int = 4096
MAX_VFTS: int = 256
MAX_TRACKS: int = 16
MAX_OBSTACLE_INDEX: int = 65535
#: Most physics steps one TICK may grant (sitl.clock.MAX_STEPS_PER_GRANT: a larger value made the
#: companion's grant raise and the companion exit - found by the input-validation work, issue 8).
MAX_TICK_STEPS: int = 1_000_000
#: |value| bound for positions / velocities (m, m/s): beyond it the payload is garbage.
MAX_ABS_VALUE: float = 1e7

_STATE = struct.Struct("<10d")                    # pos3 vel3 roll pitch yaw airspeed
_STATE_AUTH = struct.Struct("<B")                 # authority code (issue 12), after _STATE
#: companion authority states in STATE (``companion.authority.AuthorityState`` values), by code
AUTHORITY_CODES: tuple[str, ...] = ("engaged", "standby", "suspended", "released")
_REPORT = struct.Struct("<H6d6d16s")              # obstacle index, r, rdot, var r, var rdot, snr, t, pos3 vel3, estimator
_ECHO_HEAD = struct.Struct("<HHH")                # K, M, N
_VFTS_HEAD = struct.Struct("<HBBd3d3dddd16s")     # P, slot, vfeo, radius, leader pos3, leader vel3, pred eps, vfeo eps, t, reason
_VFT_ROW = struct.Struct("<H4d")                  # uav id, target xyz, angle
_TRACK = struct.Struct("<Hd6d36dBH16sd")          # index, t, state6, cov36, status, n_sensors, method, last fix
_TICK = struct.Struct("<I")                       # n physics steps of this cycle
_DONE = struct.Struct("<B")                       # role code
ROLE_CODES = {"companion": 1, "muav": 2, "world": 3, "launcher": 4}
_STATUS = ("ok", "degenerate", "predicted", "unobservable")


class CodecError(ValueError):
    """A payload that is not a valid Skyweave mesh message (dropped by receivers)."""


# =========================================================================== typed messages
@dataclass(frozen=True)
class StateMsg:
    """A UAV's navigation state (ENU m, m/s; attitude rad, NED heading; airspeed m/s)."""

    uav_id: int
    cycle: int
    time_s: float
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    airspeed_mps: float = 0.0
    #: issue 12: the companion's authority over its autopilot (AUTHORITY_CODES); the MUAV treats a
    #: ``released`` / ``standby`` UAV as out of the formation, the others deconflict against it
    authority: str = "engaged"

    def __post_init__(self) -> None:
        if self.authority not in AUTHORITY_CODES:
            raise CodecError(f"state: authority {self.authority!r} not in {AUTHORITY_CODES}")

    @property
    def in_formation(self) -> bool:
        """Keeps its VFT: not released (standby: about to engage, e.g. the first cycles of a SITL
        mission; suspended: retaking its mode after the autopilot's timeout fallback)."""
        return self.authority != "released"


@dataclass(frozen=True)
class ReportsMsg:
    """The range/Doppler reports of one UAV for one sensing cycle; ``obstacle_indices[j]`` is the
    scenario obstacle whose echo gave ``reports[j]`` (the echo's association). Empty: no detection."""

    uav_id: int
    cycle: int
    time_s: float
    obstacle_indices: tuple[int, ...] = ()
    reports: tuple[RangeDopplerReport, ...] = ()


@dataclass(frozen=True)
class EchoMsg:
    """DM-RS channel matrices one UAV receives (eq. 26): ``channels [K, M_J, N_J] complex64``,
    one per obstacle in ``obstacle_indices``."""

    uav_id: int
    cycle: int
    time_s: float
    obstacle_indices: tuple[int, ...]
    channels: np.ndarray


@dataclass(frozen=True)
class VftsMsg:
    """The MUAV's VFT allocation (valid at ``targets.time_s``) and its VFEO decision."""

    sender_id: int
    cycle: int
    targets: FormationTargets
    vfeo_triggered: bool = False
    predicted_eps_p_m: float = float("nan")
    vfeo_eps_p_m: float = float("nan")
    slot: int = 0       #: SLOT_NOW (VFTs at the cycle time), SLOT_AHEAD (follower target), SLOT_PLAN (VFEO, k+1)


SLOT_NOW, SLOT_AHEAD, SLOT_PLAN = 0, 1, 2


@dataclass(frozen=True)
class TrackMsg:
    index: int
    estimate: ObstacleEstimate
    last_fix_s: float


@dataclass(frozen=True)
class ObstaclesMsg:
    """The MUAV's obstacle tracks (estimate + 6x6 covariance) at ``time_s``."""

    sender_id: int
    cycle: int
    time_s: float
    tracks: tuple[TrackMsg, ...] = ()


@dataclass(frozen=True)
class TickMsg:
    """Cycle ``cycle`` starts at ``time_s`` (lockstep); the autopilots were granted ``n_steps``."""

    cycle: int
    time_s: float
    n_steps: int = 0


@dataclass(frozen=True)
class DoneMsg:
    """``role`` / ``sender_id`` finished cycle ``cycle`` (lockstep barrier)."""

    role: str
    sender_id: int
    cycle: int
    time_s: float = 0.0


Message = StateMsg | ReportsMsg | EchoMsg | VftsMsg | ObstaclesMsg | TickMsg | DoneMsg


# =========================================================================== helpers
def _time(t: float) -> float:
    if not np.isfinite(t) or abs(t) > 1e9:
        raise CodecError(f"time_s {t!r} is not finite / in range")
    return float(t)


def _head(kind: int, sender: int, cycle: int, t: float) -> bytes:
    if not 0 <= int(sender) <= 65535:
        raise CodecError(f"sender id {sender} outside u16")
    if not 0 <= int(cycle) < 2**32:
        raise CodecError(f"cycle {cycle} outside u32")
    return HEADER.pack(MAGIC, VERSION, kind, int(sender), int(cycle), _time(t))


def _text(s: str) -> bytes:
    b = str(s).encode("ascii", "replace")[:16]
    return b.ljust(16, b"\0")


def _untext(b: bytes) -> str:
    s = b.rstrip(b"\0")
    try:
        out = s.decode("ascii")
    except UnicodeDecodeError as exc:
        raise CodecError("text field is not ascii") from exc
    if not out.isprintable():
        raise CodecError("text field is not printable")
    return out


def _finite(name: str, values, bound: float = MAX_ABS_VALUE) -> None:
    a = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise CodecError(f"{name}: non-finite value")
    if np.any(np.abs(a) > bound):
        raise CodecError(f"{name}: value beyond {bound:g}")


def _vec(v) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    return float(a[0]), float(a[1]), float(a[2])


# =========================================================================== encode
def encode(msg: Message) -> bytes:
    """Bytes of ``msg`` (CodecError if it cannot be represented)."""
    if isinstance(msg, StateMsg):
        body = _STATE.pack(*_vec(msg.position_enu_m), *_vec(msg.velocity_enu_mps), float(msg.roll_rad),
                           float(msg.pitch_rad), float(msg.yaw_rad), float(msg.airspeed_mps))
        body += _STATE_AUTH.pack(AUTHORITY_CODES.index(msg.authority))
        return _head(KIND_STATE, msg.uav_id, msg.cycle, msg.time_s) + body
    if isinstance(msg, ReportsMsg):
        if len(msg.reports) > MAX_REPORTS or len(msg.reports) != len(msg.obstacle_indices):
            raise CodecError(f"reports: {len(msg.reports)} reports for {len(msg.obstacle_indices)} indices "
                             f"(max {MAX_REPORTS})")
        out = [_head(KIND_REPORTS, msg.uav_id, msg.cycle, msg.time_s), struct.pack("<B", len(msg.reports))]
        for j, r in zip(msg.obstacle_indices, msg.reports):
            out.append(_REPORT.pack(int(j), r.range_m, r.range_rate_mps, r.range_var_m2, r.range_rate_var_m2ps2,
                                    r.snr_db, r.time_s, *_vec(r.sensor_position_enu_m),
                                    *_vec(r.sensor_velocity_enu_mps), _text(r.estimator)))
        return b"".join(out)
    if isinstance(msg, EchoMsg):
        ch = np.ascontiguousarray(msg.channels, dtype=np.complex64)
        if ch.ndim != 3 or ch.shape[0] != len(msg.obstacle_indices):
            raise CodecError(f"echo channels must be [K, M, N] with K = {len(msg.obstacle_indices)}, got {ch.shape}")
        k, m, n = ch.shape
        idx = struct.pack(f"<{k}H", *[int(i) for i in msg.obstacle_indices])
        return (_head(KIND_ECHO, msg.uav_id, msg.cycle, msg.time_s) + _ECHO_HEAD.pack(k, m, n) + idx
                + ch.astype("<c8").tobytes())
    if isinstance(msg, VftsMsg):
        ft = msg.targets
        p = len(ft.uav_ids)
        out = [_head(KIND_VFTS, msg.sender_id, msg.cycle, ft.time_s),
               _VFTS_HEAD.pack(p, int(msg.slot), int(bool(msg.vfeo_triggered)), ft.radius_m, *_vec(ft.leader_position_enu_m),
                               *_vec(ft.leader_velocity_enu_mps), float(msg.predicted_eps_p_m),
                               float(msg.vfeo_eps_p_m), ft.time_s, _text(ft.reason))]
        for i in range(p):
            out.append(_VFT_ROW.pack(ft.uav_ids[i], *_vec(ft.targets_enu_m[i]), float(ft.angles_rad[i])))
        return b"".join(out)
    if isinstance(msg, ObstaclesMsg):
        if len(msg.tracks) > MAX_TRACKS:
            raise CodecError(f"{len(msg.tracks)} tracks > {MAX_TRACKS}")
        out = [_head(KIND_OBSTACLES, msg.sender_id, msg.cycle, msg.time_s), struct.pack("<B", len(msg.tracks))]
        for tr in msg.tracks:
            e = tr.estimate
            out.append(_TRACK.pack(int(tr.index), e.time_s, *_vec(e.position_enu_m), *_vec(e.velocity_enu_mps),
                                   *np.asarray(e.covariance, dtype=np.float64).ravel(), _STATUS.index(e.status),
                                   int(e.n_sensors), _text(e.method), float(tr.last_fix_s)))
        return b"".join(out)
    if isinstance(msg, TickMsg):
        return _head(KIND_TICK, 0, msg.cycle, msg.time_s) + _TICK.pack(int(msg.n_steps))
    if isinstance(msg, DoneMsg):
        return _head(KIND_DONE, msg.sender_id, msg.cycle, msg.time_s) + _DONE.pack(ROLE_CODES[msg.role])
    raise CodecError(f"cannot encode {type(msg).__name__}")


# =========================================================================== decode
def peek_header(payload: bytes) -> tuple[int, int, int, float]:
    """``(kind, sender_id, cycle, time_s)`` of a payload (CodecError if the header is bad)."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) < HEADER.size:
        raise CodecError(f"payload of {len(payload)} bytes is shorter than the {HEADER.size}-byte header")
    magic, ver, kind, sender, cycle, t = HEADER.unpack_from(payload, 0)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}")
    if ver != VERSION:
        raise CodecError(f"unsupported version {ver} (this build speaks {VERSION})")
    if kind not in KIND_NAMES:
        raise CodecError(f"unknown kind {kind}")
    if not np.isfinite(t) or abs(t) > 1e9:
        raise CodecError(f"header time {t!r} not finite / in range")
    return kind, sender, cycle, t


def _size(payload, expected: int, what: str) -> None:
    if len(payload) != expected:
        raise CodecError(f"{what}: {len(payload)} bytes, expected {expected}")


def _counted(payload, o: int, limit: int, record_size: int, what: str) -> int:
    """Read the one-byte record count at ``o``, check it against ``limit`` and the
    payload size (``o + 1 + n * record_size``); return ``n``."""
    if len(payload) < o + 1:
        raise CodecError(f"{what}: missing count")
    n = payload[o]
    if n > limit:
        raise CodecError(f"{what}: count {n} > {limit}")
    _size(payload, o + 1 + n * record_size, what)
    return n


def decode(payload: bytes) -> Message:
    """The typed message in ``payload``; CodecError naming the problem if it is invalid."""
    payload = bytes(payload)
    kind, sender, cycle, t = peek_header(payload)
    o = HEADER.size
    try:
        if kind == KIND_STATE:
            _size(payload, o + _STATE.size + _STATE_AUTH.size, "state")
            v = _STATE.unpack_from(payload, o)
            _finite("state", v)
            (code,) = _STATE_AUTH.unpack_from(payload, o + _STATE.size)
            if code >= len(AUTHORITY_CODES):
                raise CodecError(f"state: authority code {code} unknown")
            auth = AUTHORITY_CODES[code]
            return StateMsg(check_uav_id(sender), cycle, t, np.array(v[0:3]), np.array(v[3:6]), *v[6:10],
                            authority=auth)
        if kind == KIND_REPORTS:
            n = _counted(payload, o, MAX_REPORTS, _REPORT.size, "reports")
            idx, reps = [], []
            for j in range(n):
                f = _REPORT.unpack_from(payload, o + 1 + j * _REPORT.size)
                _finite("report", f[1:13])
                if f[3] <= 0 or f[4] <= 0 or f[1] < 0:
                    raise CodecError("report: range < 0 or variance <= 0")
                idx.append(f[0])
                reps.append(RangeDopplerReport(uav_id=check_uav_id(sender), time_s=f[6], range_m=f[1],
                                               range_rate_mps=f[2], range_var_m2=f[3], range_rate_var_m2ps2=f[4],
                                               snr_db=f[5], sensor_position_enu_m=np.array(f[7:10]),
                                               sensor_velocity_enu_mps=np.array(f[10:13]),
                                               estimator=_untext(f[13])))
            return ReportsMsg(check_uav_id(sender), cycle, t, tuple(idx), tuple(reps))
        if kind == KIND_ECHO:
            if len(payload) < o + _ECHO_HEAD.size:
                raise CodecError("echo: missing shape")
            k, m, n = _ECHO_HEAD.unpack_from(payload, o)
            if not (0 <= k <= MAX_ECHO_CHANNELS and 1 <= m <= MAX_ECHO_SYMBOLS and 1 <= n <= MAX_ECHO_SUBCARRIERS):
                raise CodecError(f"echo: shape ({k}, {m}, {n}) out of bounds")
            o2 = o + _ECHO_HEAD.size
            _size(payload, o2 + 2 * k + 8 * k * m * n, "echo")
            idx = struct.unpack_from(f"<{k}H", payload, o2)
            ch = np.frombuffer(payload, dtype="<c8", count=k * m * n, offset=o2 + 2 * k).reshape(k, m, n)
            if not np.all(np.isfinite(ch.view(np.float32))):
                raise CodecError("echo: non-finite channel value")
            return EchoMsg(check_uav_id(sender), cycle, t, tuple(idx), ch.astype(np.complex64))
        if kind == KIND_VFTS:
            if len(payload) < o + _VFTS_HEAD.size:
                raise CodecError("vfts: missing head")
            h = _VFTS_HEAD.unpack_from(payload, o)
            p = h[0]
            if not 1 <= p <= MAX_VFTS:
                raise CodecError(f"vfts: {p} targets outside [1, {MAX_VFTS}]")
            _size(payload, o + _VFTS_HEAD.size + p * _VFT_ROW.size, "vfts")
            if h[1] > SLOT_PLAN:
                raise CodecError(f"vfts: slot {h[1]}")
            slot = h[1]
            h = h[:1] + h[2:]
            _finite("vfts", (h[2],) + h[3:9] + (h[11],))
            rows = [_VFT_ROW.unpack_from(payload, o + _VFTS_HEAD.size + i * _VFT_ROW.size) for i in range(p)]
            _finite("vft rows", [r[1:] for r in rows])
            ids = tuple(check_uav_id(r[0]) for r in rows)
            ft = FormationTargets(time_s=h[11], uav_ids=ids, targets_enu_m=np.array([r[1:4] for r in rows]),
                                  angles_rad=np.array([r[4] for r in rows]), leader_position_enu_m=np.array(h[3:6]),
                                  leader_velocity_enu_mps=np.array(h[6:9]), radius_m=h[2], reason=_untext(h[12]))
            return VftsMsg(sender, cycle, ft, bool(h[1]), h[9], h[10], slot)
        if kind == KIND_OBSTACLES:
            n = _counted(payload, o, MAX_TRACKS, _TRACK.size, "obstacles")
            tracks = []
            for j in range(n):
                f = _TRACK.unpack_from(payload, o + 1 + j * _TRACK.size)
                _finite("track", f[1:44] + (f[47],))
                if f[44] >= len(_STATUS):
                    raise CodecError(f"track: status code {f[44]}")
                cov = np.array(f[8:44]).reshape(6, 6)
                est = ObstacleEstimate(time_s=f[1], position_enu_m=np.array(f[2:5]),
                                       velocity_enu_mps=np.array(f[5:8]), covariance=cov, status=_STATUS[f[44]],
                                       method=_untext(f[46]), n_sensors=f[45])
                tracks.append(TrackMsg(f[0], est, f[47]))
            return ObstaclesMsg(sender, cycle, t, tuple(tracks))
        if kind == KIND_TICK:
            _size(payload, o + _TICK.size, "tick")
            n_steps = _TICK.unpack_from(payload, o)[0]
            if n_steps > MAX_TICK_STEPS:
                raise CodecError(f"tick: {n_steps} steps > {MAX_TICK_STEPS}")
            return TickMsg(cycle, t, n_steps)
        if kind == KIND_DONE:
            _size(payload, o + _DONE.size, "done")
            code = _DONE.unpack_from(payload, o)[0]
            roles = {v: k for k, v in ROLE_CODES.items()}
            if code not in roles:
                raise CodecError(f"done: role code {code}")
            return DoneMsg(roles[code], sender, cycle, t)
    except CodecError:
        raise
    except (ValueError, struct.error, IndexError) as exc:       # record validation, truncated struct
        raise CodecError(f"{KIND_NAMES[kind]}: {exc}") from exc
    raise CodecError(f"unknown kind {kind}")    # pragma: no cover (peek_header checked it)


def decode_for_key(keys: Keys, key: str, payload: bytes) -> Message:
    """:func:`decode` plus the key check: the key's kind is the payload's and, for per-UAV keys,
    the sender id in the header is the id in the key (a companion cannot speak for another UAV)."""
    kind_k, id_k = keys.parse(key)
    kind, sender, _, _ = peek_header(payload)
    if KIND_NAMES[kind] != kind_k:
        raise CodecError(f"key {key!r} carries {kind_k!r}, payload is {KIND_NAMES[kind]!r}")
    if id_k and sender != id_k:
        raise CodecError(f"key {key!r} is UAV {id_k}, payload says sender {sender}")
    return decode(payload)


@dataclass
class DropCounter:
    """Counts received / dropped payloads by reason (thread-safe enough for counters under the GIL)."""

    received: int = 0
    dropped: int = 0
    reasons: Counter = field(default_factory=Counter)

    def drop(self, reason: str) -> None:
        self.dropped += 1
        self.reasons[reason.split(":")[0][:60]] += 1

    def as_dict(self) -> dict:
        return {"received": self.received, "dropped": self.dropped, "reasons": dict(self.reasons)}
