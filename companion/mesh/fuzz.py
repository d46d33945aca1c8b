"""Malformed Zenoh payloads for the mesh processes' subscriptions (see scripts/fuzz_links.py).

:func:`mesh_payloads` (pure, seeded) makes ``(class, key, payload)`` cases on the keys the mission
processes subscribe to, in classes (:data:`MESH_CLASSES`): random bytes, a bad header (magic,
version, kind byte), truncated and extended payloads, another kind's payload on a key, a wrong
sender id (header id != key id), NaN / inf and out-of-range numbers written into the body,
oversize payloads (64 - 256 kB, or an echo claiming a huge shape), keys that match a
subscription's wildcard but are not valid keys. Every case is checked to be INVALID with
:func:`companion.mesh.codec.decode_for_key` before it is used (a mutation the codec accepts is
regenerated and counted in ``codec_accepted``: a hole in the validation would show there), so
the receivers must drop and count exactly the cases on their keys.

:func:`subscriptions` says which keys each mission process subscribes to, :func:`matches`
is zenoh's key-expression matching for the ``*`` / ``**`` chunks used there (pure).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.records import FormationTargets, ObstacleEstimate, RangeDopplerReport

MESH_CLASSES: tuple[str, ...] = ("random", "bad_header", "truncated", "extended", "kind_mismatch", "wrong_sender",
                                 "nan_fields", "out_of_range", "oversize", "bad_key")
CLASS_WEIGHTS: dict[str, float] = {"random": 0.12, "bad_header": 0.1, "truncated": 0.12, "extended": 0.1,
                                   "kind_mismatch": 0.1, "wrong_sender": 0.1, "nan_fields": 0.12,
                                   "out_of_range": 0.12, "oversize": 0.005, "bad_key": 0.115}
MAX_TRIES: int = 50
#: Header cycle of the fuzz payloads: far beyond any mission, so a mutation that keeps the header
#: valid (a bad body: counted as arrived-but-rejected for its cycle, issue 11 item 3) lands beyond
#: the inbox's future-cycle bound (dropped, counted) and cannot mark a real cycle's sender absent.
FUZZ_CYCLE: int = 2**31


def matches(expr: str, key: str) -> bool:
    """Does the key expression ``expr`` (chunks, ``*`` = one chunk, ``**`` = any number) match ``key``?"""
    e, k = expr.split("/"), key.split("/")

    def m(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(m(i + 1, jj) for jj in range(j, len(k) + 1))
        return j < len(k) and (e[i] == "*" or e[i] == k[j]) and m(i + 1, j + 1)

    return m(0, 0)


def subscriptions(keys: Keys, uav_ids) -> dict[str, list[str]]:
    """Key expressions each mission process subscribes to (companion.companion_proc, companion.muav,
    sitl.world, the launcher)."""
    out = {f"companion{u}": [keys.state("*"), keys.echo(u), keys.vfts, keys.obstacle, keys.tick, keys.muav_done,
                             keys.world_done] for u in uav_ids}
    out["muav"] = [keys.state("*"), keys.report("*"), keys.tick]
    out["world"] = [keys.state("*"), keys.tick]
    out["launcher"] = [keys.all_done]
    return out


def _valid(keys: Keys, key: str, rng) -> bytes:
    """A valid payload for the concrete ``key`` (its kind, its sender id), of cycle :data:`FUZZ_CYCLE`."""
    kind, ident = keys.parse(key)
    u = ident or 1
    if kind == "state":
        return codec.encode(codec.StateMsg(u, FUZZ_CYCLE, 1.5, rng.normal(size=3), rng.normal(size=3), 0.1, 0.0, 1.0, 25.0))
    if kind == "report":
        reps = tuple(RangeDopplerReport(uav_id=u, time_s=1.0, range_m=50.0 + j, range_rate_mps=-3.0, range_var_m2=0.1,
                                        range_rate_var_m2ps2=0.01, snr_db=20.0, sensor_position_enu_m=np.zeros(3),
                                        sensor_velocity_enu_mps=np.array([25.0, 0, 0]), estimator="fft")
                     for j in range(2))
        return codec.encode(codec.ReportsMsg(u, FUZZ_CYCLE, 1.5, (0, 1), reps))
    if kind == "echo":
        ch = (rng.normal(size=(1, 4, 8)) + 1j * rng.normal(size=(1, 4, 8))).astype(np.complex64)
        return codec.encode(codec.EchoMsg(u, FUZZ_CYCLE, 1.5, (0,), ch))
    if kind == "vfts":
        ft = FormationTargets(time_s=1.5, uav_ids=(1, 2), targets_enu_m=rng.normal(size=(2, 3)), angles_rad=np.zeros(2),
                              leader_position_enu_m=np.zeros(3), leader_velocity_enu_mps=np.array([25.0, 0, 0]),
                              radius_m=20.0)
        return codec.encode(codec.VftsMsg(1, FUZZ_CYCLE, ft, slot=codec.SLOT_NOW))
    if kind == "obstacle":
        est = ObstacleEstimate(time_s=1.5, position_enu_m=np.array([5.0, 0, 100]), velocity_enu_mps=np.zeros(3),
                               covariance=np.eye(6))
        return codec.encode(codec.ObstaclesMsg(1, FUZZ_CYCLE, 1.5, (codec.TrackMsg(0, est, 1.5),)))
    if kind == "tick":
        return codec.encode(codec.TickMsg(FUZZ_CYCLE, 1.5, 60))
    if kind == "done":
        role = "companion" if "/uav/" in key else ("world" if "/world/" in key else "muav")
        return codec.encode(codec.DoneMsg(role, ident, FUZZ_CYCLE, 1.5))
    raise ValueError(f"no valid payload for key {key!r}")          # pragma: no cover


def fuzz_keys(keys: Keys, uav_ids) -> list[str]:
    """Concrete keys the fuzzer targets: every mission key with a subscriber, plus a UAV id that
    is not in the mission."""
    ids = list(uav_ids)
    out = [keys.state(u) for u in ids] + [keys.state(max(ids) + 76)] + [keys.report(u) for u in ids]
    out += [keys.echo(u) for u in ids] + [keys.vfts, keys.obstacle, keys.tick]
    out += [keys.uav_done(u) for u in ids] + [keys.world_done, keys.muav_done]
    return out


BAD_KEYS = ("uav/abc/state", "uav/0/state", "uav/70000/state", "uav/-1/report", "uav/1.5/report", "x/y/done",
            "uav/1/extra/done", "alive/companion/done")


@dataclass
class MeshFuzzCases:
    """What :func:`mesh_payloads` made: ``cases`` (class, key, payload) and how many mutations the
    codec accepted (regenerated; 0 means every mutation class is caught)."""

    cases: list[tuple[str, str, bytes]]
    codec_accepted: dict[str, int] = field(default_factory=dict)


def _float_slots(kind: str, payload: bytes) -> tuple[list[int], str]:
    """Payload offsets of the VALIDATED float fields of a valid payload of ``kind`` and their
    format (``"<d"``; ``"<f"`` for the echo's complex64 samples)."""
    h = codec.HEADER.size
    if kind == "state":
        return [h + 8 * i for i in range(10)], "<d"
    if kind == "report":
        n = payload[h]
        return [h + 1 + j * codec._REPORT.size + 2 + 8 * i for j in range(n) for i in range(12)], "<d"
    if kind == "vfts":
        p = struct.unpack_from("<H", payload, h)[0]
        head = [h + 3 + 8 * i for i in (0, 1, 2, 3, 4, 5, 6, 9)]     # radius, leader pos/vel, time (not the eps)
        rows = [h + codec._VFTS_HEAD.size + r * codec._VFT_ROW.size + 2 + 8 * i for r in range(p) for i in range(4)]
        return head + rows, "<d"
    if kind == "obstacle":
        n = payload[h]
        return [h + 1 + j * codec._TRACK.size + o for j in range(n) for o in [2 + 8 * i for i in range(43)] + [365]], "<d"
    if kind == "echo":
        k = struct.unpack_from("<H", payload, h)[0]
        start = h + codec._ECHO_HEAD.size + 2 * k
        return list(range(start, len(payload), 4)), "<f"
    return [], "<d"


def _put_number(keys: Keys, key: str, p: bytes, rng, values) -> bytes | None:
    """``p`` with one validated float field set to one of ``values`` (None: the kind has none)."""
    slots, fmt = _float_slots(keys.parse(key)[0], p)
    if not slots:
        return None
    b = bytearray(p)
    struct.pack_into(fmt, b, slots[int(rng.integers(len(slots)))], float(values[int(rng.integers(len(values)))]))
    return bytes(b)


def class_draw(n: int, classes, weights: dict[str, float]) -> tuple[list[str], np.ndarray]:
    """The fuzz classes with a positive weight and their draw probabilities (shared by the Zenoh
    and the MAVLink fuzzers); ValueError for ``n < 0`` or no positive weight."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    names = [c for c in classes if weights.get(c, 0) > 0]
    if not names:
        raise ValueError("no fuzz class has a positive weight")
    p = np.array([float(weights[c]) for c in names])
    return names, p / p.sum()


def mesh_payloads(rng, n: int, keys: Keys, uav_ids, weights: dict[str, float] | None = None) -> MeshFuzzCases:
    """``n`` invalid ``(class, key, payload)`` cases (module docstring)."""
    names, p = class_draw(n, MESH_CLASSES, CLASS_WEIGHTS if weights is None else weights)
    tkeys = fuzz_keys(keys, uav_ids)
    per_uav = [k for k in tkeys if keys.parse(k)[1]]
    out = MeshFuzzCases([])
    valid_cache: dict[str, bytes] = {k: _valid(keys, k, rng) for k in tkeys}
    for ci in rng.choice(len(names), size=n, p=p):
        kind = names[int(ci)]
        for _ in range(MAX_TRIES):
            key = (per_uav if kind == "wrong_sender" else tkeys)[int(rng.integers(len(per_uav) if kind == "wrong_sender"
                                                                                  else len(tkeys)))]
            v = valid_cache[key]
            if kind == "random":
                data = rng.bytes(int(rng.integers(0, 301)))
            elif kind == "bad_header":
                b = bytearray(v)
                j = int(rng.integers(3))
                if j == 0:
                    b[int(rng.integers(4))] ^= int(rng.integers(1, 256))          # magic
                elif j == 1:
                    b[4] = (codec.VERSION + int(rng.integers(1, 256))) % 256         # version
                else:
                    b[5] = int(rng.choice([0] + list(range(len(codec.KIND_NAMES) + 1, 256))))   # kind
                data = bytes(b)
            elif kind == "truncated":
                data = v[:int(rng.integers(0, len(v)))]
            elif kind == "extended":
                data = v + rng.bytes(int(rng.integers(1, 200)))
            elif kind == "kind_mismatch":
                other = tkeys[int(rng.integers(len(tkeys)))]
                data = valid_cache[other]
                if keys.parse(other)[0] == keys.parse(key)[0]:
                    continue
            elif kind == "wrong_sender":
                kk, ident = keys.parse(key)
                b = bytearray(v)
                struct.pack_into("<H", b, codec.SENDER_OFFSET, (ident + int(rng.integers(1, 65535))) % 65536)
                data = bytes(b)
            elif kind == "nan_fields":
                data = _put_number(keys, key, v, rng, (np.nan, np.inf, -np.inf))
                if data is None:
                    continue
            elif kind == "out_of_range":
                kk = keys.parse(key)[0]
                if kk == "echo":                        # the echo's samples have no range bound
                    continue
                if kk == "tick":                        # more physics steps than a grant may hold
                    b = bytearray(v)
                    struct.pack_into("<I", b, codec.HEADER.size, int(rng.integers(codec.MAX_TICK_STEPS + 1, 2**32)))
                    data = bytes(b)
                else:
                    data = _put_number(keys, key, v, rng, (1e12, -1e12, 1e300, -5.0e8))
                if data is None:
                    continue
            elif kind == "oversize":
                if keys.parse(key)[0] == "echo" and rng.random() < 0.5:
                    b = bytearray(v)
                    struct.pack_into("<HHH", b, codec.HEADER.size, 8, 256, 4096)     # claims 8 x 256 x 4096
                    data = bytes(b) + rng.bytes(int(rng.integers(1, 4096)))
                else:
                    data = v[:codec.HEADER.size] + rng.bytes(int(rng.integers(65_536, 262_145)))
            else:   # bad_key: valid payload on a key that matches a wildcard subscription but is not a key
                key = f"{keys.base}/{BAD_KEYS[int(rng.integers(len(BAD_KEYS)))]}"
                data = v
            try:
                codec.decode_for_key(keys, key, data)
            except ValueError:
                out.cases.append((kind, key, data))
                break
            out.codec_accepted[kind] = out.codec_accepted.get(kind, 0) + 1
        else:
            raise RuntimeError(f"could not make an invalid {kind!r} payload in {MAX_TRIES} tries")
    return out


def expected_drops(cases, subs: dict[str, list[str]]) -> dict[str, int]:
    """Per process: how many cases land on a key it subscribes to (each must be dropped and counted)."""
    return {proc: sum(sum(matches(e, key) for e in exprs) for _, key, _ in cases) for proc, exprs in subs.items()}
