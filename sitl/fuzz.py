"""Malformed MAVLink into a LIVE SITL autopilot process (``skyweave sitl``) over its UDP port.

:func:`mavlink_frames` (pure, seeded) makes one UDP datagram per case, in classes
(:data:`MAVLINK_CLASSES`): random bytes, truncated frames, extended frames (a longer payload
with a valid CRC: legal MAVLink 2 extension bytes; or trailing garbage after a frame), bad CRC,
valid CRC with garbage fields (random payload bytes of a message type the autopilot handles),
wrong length byte, NaN / inf fields, wrong target / sender ids, oversize datagrams (up to 60 kB),
unknown message ids, unknown incompat flags / a signed flag without signature, MAVLink 1 garbage.

:func:`fuzz_sitl` starts the autopilot in lockstep (so nothing is lost: every batch is in the
socket before the grant that drains it), sends the datagrams, checks that the process still
flies and answers (GUIDED + armed, a PARAM_SET echoed, setpoints accepted), stops it and
accounts for every datagram from the process's own counters (``sitl.autopilot`` stats)::

    rx_dgrams          == fuzz datagrams + health-check datagrams          (all received, counted)
    rx_dgrams_no_msg   : datagrams from which no message was decoded       (invalid: dropped)
    rx_msgs            = rejected + accepted messages, where
    rejected           = wrong_tgt + bad_setpt + ign_mode + unsup_cmd + bad_cmd + param_rej
                         + handler-level unhandled types      (decoded, refused by validation)
    accepted           = the rest (well-formed, in range: e.g. a heartbeat with random fields)

so ``dropped + accepted == sent + extra``, ``extra`` = messages beyond the first in datagrams
that held several (random bytes can contain more than one frame; reported).
"""

from __future__ import annotations

import math
import os
import socket
import struct
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

from companion.mesh.fuzz import class_draw
from sitl.client import SitlProcess
from sitl.clock import LockstepCoordinator

MAVLINK_CLASSES: tuple[str, ...] = ("random", "truncated", "extended", "bad_crc", "garbage_fields", "wrong_length",
                                    "nan_fields", "wrong_ids", "oversize", "unknown_msgid", "bad_flags", "v1_garbage")
#: Share of each class (oversize datagrams are big: keep them rare).
CLASS_WEIGHTS: dict[str, float] = {"random": 0.12, "truncated": 0.1, "extended": 0.08, "bad_crc": 0.1,
                                   "garbage_fields": 0.15, "wrong_length": 0.08, "nan_fields": 0.1, "wrong_ids": 0.08,
                                   "oversize": 0.01, "unknown_msgid": 0.06, "bad_flags": 0.06, "v1_garbage": 0.06}
#: Message types the autopilot handles: their payloads are filled with random bytes (valid CRC).
GARBAGE_TYPES: tuple[str, ...] = ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_INT",
                                  "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ", "REQUEST_DATA_STREAM", "HEARTBEAT",
                                  "TIMESYNC", "MISSION_COUNT", "MISSION_CLEAR_ALL", "FILE_TRANSFER_PROTOCOL",
                                  "SYSTEM_TIME", "PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST")
#: Counters of messages that were decoded but refused (see the module docstring).
REJECT_COUNTERS: tuple[str, ...] = ("wrong_tgt", "bad_setpt", "ign_mode", "unsup_cmd", "bad_cmd", "param_rej")
FUZZ_SYSID, FUZZ_COMPID = 255, 190
MAX_BATCH_DGRAMS: int = 400
MAX_BATCH_BYTES: int = 400_000


def v2_frame(msgid: int, payload: bytes, *, sysid: int = FUZZ_SYSID, compid: int = FUZZ_COMPID, seq: int = 0,
             incompat: int = 0, crc_extra: int | None = None) -> bytes:
    """A MAVLink 2 frame with a correct CRC for ``msgid`` (``crc_extra`` of the dialect unless given)."""
    if crc_extra is None:
        crc_extra = mavlink.mavlink_map[msgid].crc_extra
    if not 0 <= len(payload) <= 255:
        raise ValueError(f"payload of {len(payload)} bytes outside [0, 255]")
    head = struct.pack("<BBBBBBB", mavlink.PROTOCOL_MARKER_V2, len(payload), incompat, 0, seq & 255, sysid, compid)
    head += struct.pack("<I", msgid)[:3]
    c = x25crc(head[1:] + payload)
    c.accumulate(bytes([crc_extra]))
    return head + payload + struct.pack("<H", c.crc)


class _Packer:
    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, srcSystem=FUZZ_SYSID, srcComponent=FUZZ_COMPID)

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def good_setpoint(self, thrust: float = 0.5) -> bytes:
        return self.pack(self.mav.set_attitude_target_encode(0, self.sysid, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, thrust))

    def bases(self) -> list[bytes]:
        """Valid frames that mutations start from."""
        m, s = self.mav, self.sysid
        return [self.good_setpoint(),
                self.pack(m.command_long_encode(s, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)),
                self.pack(m.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)),
                self.pack(m.param_request_read_encode(s, 1, b"GUID_TIMEOUT", -1)),
                self.pack(m.set_position_target_local_ned_encode(0, s, 1, 1, 0b110111111000, 0, 0, -100,
                                                                 0, 0, 0, 0, 0, 0, 0, 0))]

    def nan_frames(self) -> list[bytes]:
        m, s, nan, inf = self.mav, self.sysid, float("nan"), float("inf")
        q = [1.0, 0, 0, 0]
        return [self.pack(m.set_attitude_target_encode(0, s, 1, 7, [nan, 0, 0, 0], 0, 0, 0, 0.5)),
                self.pack(m.set_attitude_target_encode(0, s, 1, 7, q, 0, 0, 0, nan)),
                self.pack(m.set_attitude_target_encode(0, s, 1, 7, q, 0, 0, 0, inf)),
                self.pack(m.set_attitude_target_encode(0, s, 1, 7, [inf, -inf, 0, 0], nan, nan, nan, 0.5)),
                self.pack(m.set_position_target_local_ned_encode(0, s, 1, 1, 0b110111111000, nan, 0, nan,
                                                                 0, 0, 0, 0, 0, 0, 0, 0)),
                self.pack(m.command_long_encode(s, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, nan, nan, 0, 0, 0, 0, 0)),
                self.pack(m.command_long_encode(s, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, nan, 0, 0, 0, 0, 0)),
                self.pack(m.command_long_encode(s, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, 0, 0, 0, 0, 0, 0)),
                self.pack(m.param_set_encode(s, 1, b"GUID_TIMEOUT", nan, mavlink.MAV_PARAM_TYPE_REAL32)),
                self.pack(m.param_set_encode(s, 1, b"SR_ATTITUDE", inf, mavlink.MAV_PARAM_TYPE_REAL32))]

    def wrong_id_frames(self, rng) -> list[bytes]:
        m = self.mav
        other = int(rng.choice([x for x in range(2, 255) if x != self.sysid]))
        old = m.srcSystem, m.srcComponent
        m.srcSystem, m.srcComponent = int(rng.integers(1, 256)), int(rng.integers(0, 256))
        try:
            q = [1.0, 0, 0, 0]
            return [self.pack(m.set_attitude_target_encode(0, other, 1, 7, q, 0, 0, 0, 0.5)),
                    self.pack(m.set_attitude_target_encode(0, self.sysid, 77, 7, q, 0, 0, 0, 0.5)),
                    self.pack(m.command_long_encode(other, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                                    0, 0, 0, 0, 0)),
                    self.pack(m.set_mode_encode(other, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)),
                    self.pack(m.param_set_encode(other, 1, b"GUID_TIMEOUT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))]
        finally:
            m.srcSystem, m.srcComponent = old


def _wire_len(name: str) -> int:
    """Payload length on the wire of message ``name`` (all fields incl. extensions)."""
    return getattr(mavlink, "MAVLink_" + name.lower() + "_message").unpacker.size


def mavlink_frames(rng, n: int, sysid: int = 1, weights: dict[str, float] | None = None) -> list[tuple[str, bytes]]:
    """``n`` malformed UDP datagrams ``(class, bytes)`` for an autopilot of ``sysid`` (see the module doc)."""

    names, p = class_draw(n, MAVLINK_CLASSES, CLASS_WEIGHTS if weights is None else weights)
    pk = _Packer(sysid)
    bases, nans = pk.bases(), pk.nan_frames()
    garbage_ids = [getattr(mavlink, "MAVLINK_MSG_ID_" + t) for t in GARBAGE_TYPES]
    garbage_len = {i: _wire_len(mavlink.mavlink_map[i].msgname) for i in garbage_ids}
    known = set(mavlink.mavlink_map)
    out = []
    kinds = rng.choice(len(names), size=n, p=p)
    for ki in kinds:
        kind = names[int(ki)]
        base = bases[int(rng.integers(len(bases)))]
        if kind == "random":
            data = rng.bytes(int(rng.integers(1, 301)))
        elif kind == "truncated":
            data = base[:int(rng.integers(1, len(base)))]
        elif kind == "extended":
            if rng.random() < 0.5:           # longer payload, valid CRC (MAVLink 2 extension bytes)
                mid = base[7] | base[8] << 8 | base[9] << 16
                pl = base[10:10 + base[1]]
                extra = rng.bytes(int(rng.integers(1, 255 - len(pl) + 1)))
                data = v2_frame(mid, pl + extra, sysid=base[5], compid=base[6], seq=base[4])
            else:                            # trailing garbage after a frame
                data = base + rng.bytes(int(rng.integers(1, 200)))
        elif kind == "bad_crc":
            b = bytearray(base)
            if rng.random() < 0.5:
                b[-1 - int(rng.integers(2))] ^= int(rng.integers(1, 256))
            else:
                b[int(rng.integers(3, len(b) - 2))] ^= int(rng.integers(1, 256))
            data = bytes(b)
        elif kind == "garbage_fields":
            mid = garbage_ids[int(rng.integers(len(garbage_ids)))]
            data = v2_frame(mid, rng.bytes(garbage_len[mid]), seq=int(rng.integers(256)))
        elif kind == "wrong_length":
            b = bytearray(base)
            new = int(rng.integers(256))
            b[1] = new if new != b[1] else (new + 1) % 256
            data = bytes(b)
        elif kind == "nan_fields":
            data = nans[int(rng.integers(len(nans)))]
        elif kind == "wrong_ids":
            ws = pk.wrong_id_frames(rng)
            data = ws[int(rng.integers(len(ws)))]
        elif kind == "oversize":
            size = int(rng.integers(1500, 60_001))
            if rng.random() < 0.5:
                data = rng.bytes(size)
            else:                            # many truncated frames in one datagram
                chunks, total = [], 0
                while total < size:
                    f = bases[int(rng.integers(len(bases)))]
                    f = f[:int(rng.integers(1, len(f)))]
                    chunks.append(f)
                    total += len(f)
                data = b"".join(chunks)
        elif kind == "unknown_msgid":
            while True:
                mid = int(rng.integers(1, 1 << 24))
                if mid not in known:
                    break
            data = v2_frame(mid, rng.bytes(int(rng.integers(0, 256))), crc_extra=int(rng.integers(256)))
        elif kind == "bad_flags":
            b = bytearray(base)
            if rng.random() < 0.5:
                b[2] = int(rng.integers(2, 256))       # unknown incompat flags
            else:
                b[2] = mavlink.MAVLINK_IFLAG_SIGNED    # "signed" without the 13-byte signature
            data = bytes(b)
        else:   # v1_garbage: MAVLink 1 framing, random id / payload / CRC
            ln = int(rng.integers(0, 256))
            data = (bytes([mavlink.PROTOCOL_MARKER_V1, ln, int(rng.integers(256)), int(rng.integers(256)),
                           int(rng.integers(256)), int(rng.integers(256))]) + rng.bytes(ln) + rng.bytes(2))
        out.append((kind, data))
    return out


# ============================================================================ a live process
@dataclass
class FuzzResult:
    """One row of the fuzz table."""

    target: str
    sent: int
    received: int
    dropped: int
    accepted: int
    crashes: int
    extra: int = 0
    detail: dict = field(default_factory=dict)

    @property
    def counted(self) -> int:
        """Inputs accounted for (a datagram that held several messages counts once: ``extra``)."""
        return self.dropped + self.accepted - self.extra


def _drain(sock) -> list:
    mav = mavlink.MAVLink(None)
    msgs = []
    while True:
        try:
            data = sock.recv(65535)
        except (BlockingIOError, InterruptedError):
            return msgs
        try:
            msgs += mav.parse_buffer(data) or []
        except Exception:
            pass


def fuzz_sitl(n: int, seed: int = 0, *, model: str = "jsbsim", progress: bool = True,
              weights: dict[str, float] | None = None) -> FuzzResult:
    """Send :func:`mavlink_frames` ``(default_rng(seed), n)`` into a live ``sitl.autopilot`` and account
    for every datagram (module docstring). ``crashes`` counts a dead process, a non-zero exit code
    and exceptions caught in its handlers."""
    import numpy as np


    rng = np.random.default_rng(seed)
    # made before the autopilot starts: on a loaded machine making 100 000 frames outlasted its
    # lockstep idle timeout
    frames = mavlink_frames(rng, n, 1, weights)
    proc = SitlProcess(model=model, idle_timeout_s=600.0, extra_args=["--armed", "--mode", "GUIDED"]).start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    addr = ("127.0.0.1", proc.port)
    coord = None
    health: dict = {}
    n_health = 0
    try:
        coord = LockstepCoordinator([("127.0.0.1", proc.lockstep_port)], timeout_s=120.0)
        coord.step(1)                               # up and stepping (JSBSim start-up on a loaded machine)
        by_class: dict[str, int] = {}
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=n, desc="fuzz MAVLink -> sitl", unit="frame")
        nb, bb = 0, 0
        for kind, data in frames:
            sock.sendto(data, addr)
            by_class[kind] = by_class.get(kind, 0) + 1
            nb += 1
            bb += len(data) + 512
            if nb >= MAX_BATCH_DGRAMS or bb >= MAX_BATCH_BYTES:
                coord.step(1)                       # the autopilot drains the socket before stepping
                _drain(sock)
                if bar is not None:
                    bar.update(nb)
                nb, bb = 0, 0
                if not proc.alive():
                    break
        coord.step(1)
        if bar is not None:
            bar.update(nb)
            bar.close()
        _drain(sock)
        # health check: back to GUIDED + armed, 10 good setpoints, a PARAM_SET echoed
        pk = _Packer(proc.sysid)
        m = pk.mav
        check = [pk.pack(m.command_long_encode(proc.sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15, 0, 0, 0, 0, 0)),
                 pk.pack(m.command_long_encode(proc.sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                               1, 0, 0, 0, 0, 0, 0))]
        for d in check:
            sock.sendto(d, addr)
            coord.step(1)
        sp_wanted = 10
        for _ in range(sp_wanted):
            sock.sendto(pk.good_setpoint(0.6), addr)
            coord.step(2)
        sock.sendto(pk.pack(m.param_set_encode(proc.sysid, 1, b"WP_LOITER_RAD", 91.0,
                                               mavlink.MAV_PARAM_TYPE_REAL32)), addr)
        n_health = len(check) + sp_wanted + 1
        got = []
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            coord.step(10)
            got += _drain(sock)
            if any(x.get_type() == "PARAM_VALUE" and x.param_id == "WP_LOITER_RAD" for x in got) \
                    and any(x.get_type() == "HEARTBEAT" for x in got):
                break
        acks = [x for x in got if x.get_type() == "COMMAND_ACK"]
        hb = [x for x in got if x.get_type() == "HEARTBEAT"]
        pv = [x for x in got if x.get_type() == "PARAM_VALUE" and x.param_id == "WP_LOITER_RAD"]
        health = {"param_echoed": bool(pv) and math.isclose(pv[-1].param_value, 91.0),
                  "heartbeat": bool(hb), "guided": bool(hb) and hb[-1].custom_mode == 15,
                  "armed": bool(hb) and bool(hb[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                  "acks": len(acks)}
    finally:
        alive_at_end = proc.alive()
        if coord is not None:
            coord.close()
        sock.close()
        rc = proc.stop()
    st = proc.stats() if proc.stats_path.exists() else {}
    log = proc.log()
    proc.cleanup()
    c = st.get("counters", {})
    # a message whose handler raised (caught, ``handler_ex``) was not acted on: dropped, and a crash
    rejected = sum(c.get(k, 0) for k in REJECT_COUNTERS + ("handler_ex",)) + sum(st.get("unhandled_types", {}).values())
    rx_msgs = c.get("rx_msgs", 0)
    accepted_all = rx_msgs - rejected
    no_msg = st.get("rx_dgrams_no_msg", 0)
    received = st.get("rx_dgrams", 0) - n_health
    with_msg = st.get("rx_dgrams", 0) - no_msg
    extra = rx_msgs - with_msg
    crashes = int(not alive_at_end) + int(rc != 0) + c.get("handler_ex", 0) + int("Traceback" in log)
    return FuzzResult("sitl autopilot (MAVLink UDP)", n, received, no_msg + rejected, accepted_all - n_health,
                      crashes, extra,
                      {"by_class": by_class if n else {}, "health": health, "exit_code": rc,
                       "counters": c, "unhandled_types": st.get("unhandled_types", {}),
                       "rx_dgrams": st.get("rx_dgrams", 0), "rx_dgrams_no_msg": no_msg, "health_dgrams": n_health})
