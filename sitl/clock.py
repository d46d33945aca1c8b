"""Simulation clocks: lockstep (step grants over UDP) and realtime (wall clock x speed).

Lockstep protocol (version 1), one small UDP datagram each way, little endian::

    GRANT  coordinator -> participant   "SWLS" u8 version=1 u8 kind=1 u16 0  u32 seq  u32 n_steps
    DONE   participant -> coordinator   "SWLS" u8 version=1 u8 kind=2 u16 0  u32 seq  u64 step_count  u64 sim_time_us

* The coordinator owns the simulated time. ``LockstepCoordinator.step(n)`` sends
  GRANT(seq, n) to every participant and returns once each has answered
  DONE(seq). A participant that received a GRANT runs exactly ``n`` physics
  steps, then sends DONE to the address the GRANT came from.
* Every wait is bounded: the coordinator re-sends the GRANT to the silent
  participants every ``resend_s`` (a lost GRANT or DONE costs one resend, not a
  hang) and raises :class:`LockstepTimeout` naming them after ``timeout_s``.
  A participant that gets a GRANT with the seq it already ran answers DONE again
  without stepping (idempotent), so a resend never doubles a step.
* Inputs (MAVLink setpoints, commands) are applied at grant boundaries: the
  autopilot reads its MAVLink socket before it runs a grant and not during it, so
  that what a client sent before ``step()`` is what the grant sees, and the same
  inputs give the same trajectory. A grant of ``n`` steps therefore delays an
  input by up to ``n`` physics steps: clients that need a tighter loop grant
  fewer steps at a time.
* Many participants (N SITL processes, companions, world, MUAV) share one
  coordinator: each step waits for all of them, so nobody runs ahead.

Authenticated protocol (version 2, issue 13 row 8; on whenever MAVLink signing is on): the same
fields with ``version=2`` followed by a 16-byte tag ``HMAC-SHA256(key, datagram[:-16])[:16]``
(truncated to 128 bits, NIST SP 800-107 allows >= 64), with one 32-byte key per run
(``RUN/keys/lockstep.key``, 0600). A participant with a key drops (and counts) every datagram
whose tag does not verify, and a GRANT whose seq is older than the last one it ran (a replay);
the seq of one coordinator increases monotonically, so a captured GRANT can only be re-acknowledged
(same seq, no steps), never run again. The coordinator drops DONEs that do not verify.

Pure parts (encode/decode, :class:`GrantTracker`) are socket-free for unit tests.
"""

from __future__ import annotations

import hashlib
import hmac
import select
import socket
import struct
import time
from dataclasses import dataclass

#: Magic bytes that start every lockstep datagram.
LOCKSTEP_MAGIC: bytes = b"SWLS"
#: Protocol version carried in every datagram.
LOCKSTEP_VERSION: int = 1
#: Version of the authenticated protocol (HMAC tag appended).
LOCKSTEP_VERSION_AUTH: int = 2
#: Truncated HMAC-SHA256 tag length, bytes (128 bits).
TAG_LEN_BYTES: int = 16
#: Lockstep key length, bytes.
LOCKSTEP_KEY_LEN_BYTES: int = 32
KIND_GRANT: int = 1
KIND_DONE: int = 2

_HEADER = struct.Struct("<4sBBH")
_GRANT = struct.Struct("<4sBBHII")
_DONE = struct.Struct("<4sBBHIQQ")

#: Largest grant one datagram may ask for (a guard against a corrupted count).
MAX_STEPS_PER_GRANT: int = 1_000_000


class LockstepTimeout(TimeoutError):
    """Some participant did not answer a grant within the coordinator's timeout."""


@dataclass(frozen=True)
class Grant:
    seq: int
    n_steps: int


@dataclass(frozen=True)
class Done:
    seq: int
    step_count: int
    sim_time_us: int


def _check_key(key: bytes | None) -> bytes | None:
    if key is not None and len(key) != LOCKSTEP_KEY_LEN_BYTES:
        raise ValueError(f"lockstep key must be {LOCKSTEP_KEY_LEN_BYTES} bytes, got {len(key)}")
    return None if key is None else bytes(key)


def tag(key: bytes, body: bytes) -> bytes:
    """``HMAC-SHA256(key, body)[:TAG_LEN_BYTES]``: the authentication tag of one datagram body."""
    return hmac.new(bytes(key), bytes(body), hashlib.sha256).digest()[:TAG_LEN_BYTES]


def verify(datagram: bytes, key: bytes) -> bytes | None:
    """The body of an authenticated datagram whose tag verifies (constant-time), else ``None``."""
    if len(datagram) < _HEADER.size + TAG_LEN_BYTES:
        return None
    body, got = bytes(datagram[:-TAG_LEN_BYTES]), bytes(datagram[-TAG_LEN_BYTES:])
    if body[4] != LOCKSTEP_VERSION_AUTH or not hmac.compare_digest(tag(key, body), got):
        return None
    return body


def encode_grant(seq: int, n_steps: int, key: bytes | None = None) -> bytes:
    """GRANT(seq, n_steps); with ``key`` the authenticated form (version 2 + tag)."""
    if not 0 <= seq < 2**32:
        raise ValueError(f"seq {seq} outside u32")
    if not 1 <= n_steps <= MAX_STEPS_PER_GRANT:
        raise ValueError(f"n_steps {n_steps} outside [1, {MAX_STEPS_PER_GRANT}]")
    key = _check_key(key)
    if key is None:
        return _GRANT.pack(LOCKSTEP_MAGIC, LOCKSTEP_VERSION, KIND_GRANT, 0, seq, n_steps)
    body = _GRANT.pack(LOCKSTEP_MAGIC, LOCKSTEP_VERSION_AUTH, KIND_GRANT, 0, seq, n_steps)
    return body + tag(key, body)


def encode_done(seq: int, step_count: int, sim_time_us: int, key: bytes | None = None) -> bytes:
    """DONE(seq, step_count, sim_time_us); with ``key`` the authenticated form."""
    key = _check_key(key)
    if key is None:
        return _DONE.pack(LOCKSTEP_MAGIC, LOCKSTEP_VERSION, KIND_DONE, 0, seq, step_count, sim_time_us)
    body = _DONE.pack(LOCKSTEP_MAGIC, LOCKSTEP_VERSION_AUTH, KIND_DONE, 0, seq, step_count, sim_time_us)
    return body + tag(key, body)


def decode(datagram: bytes, key: bytes | None = None) -> Grant | Done | None:
    """Decode one lockstep datagram; ``None`` for anything malformed (never raises).

    With ``key`` only authenticated datagrams whose tag verifies decode; without, only version 1.
    """
    if key is not None:
        body = verify(datagram, key)
        if body is None:
            return None
        datagram = body
    if len(datagram) < _HEADER.size:
        return None
    magic, version, kind, _ = _HEADER.unpack_from(datagram)
    want = LOCKSTEP_VERSION if key is None else LOCKSTEP_VERSION_AUTH
    if magic != LOCKSTEP_MAGIC or version != want:
        return None
    if kind == KIND_GRANT and len(datagram) == _GRANT.size:
        _, _, _, _, seq, n = _GRANT.unpack(datagram)
        if not 1 <= n <= MAX_STEPS_PER_GRANT:
            return None
        return Grant(seq, n)
    if kind == KIND_DONE and len(datagram) == _DONE.size:
        _, _, _, _, seq, count, t_us = _DONE.unpack(datagram)
        return Done(seq, count, t_us)
    return None


class GrantTracker:
    """Participant-side bookkeeping: which grant to run, which to only re-acknowledge.

    ``accept(grant)`` returns the number of steps to run now: ``grant.n_steps`` for
    a new seq, 0 for a repeat of the last seq (the coordinator's resend after a
    lost DONE). Unauthenticated (``monotonic=False``): any seq different from the last one
    counts as new, so a restarted coordinator may begin again at 1. Authenticated
    (``monotonic=True``): a seq below the last one is a replay: ``accept`` returns ``None``
    (answer nothing, step nothing) and counts it in ``replays``.
    """

    def __init__(self, monotonic: bool = False) -> None:
        self.monotonic = bool(monotonic)
        self.last_seq: int | None = None
        self.duplicates = 0
        self.grants = 0
        self.replays = 0

    def accept(self, grant: Grant) -> int | None:
        if grant.seq == self.last_seq:
            self.duplicates += 1
            return 0
        if self.monotonic and self.last_seq is not None and grant.seq < self.last_seq:
            self.replays += 1
            return None
        self.last_seq = grant.seq
        self.grants += 1
        return grant.n_steps


class LockstepCoordinator:
    """Grants physics steps to a set of participants and waits for all of them.

    ``participants`` are ``(host, port)`` lockstep addresses (the SITL process's
    ``--lockstep-port``). Blocking, single-threaded; every wait bounded by
    ``timeout_s`` wall-clock seconds (re-sending every ``resend_s``). With ``key`` (32 bytes)
    GRANTs are authenticated and DONEs that do not verify are dropped (counted in ``stray``).
    """

    def __init__(self, participants: list[tuple[str, int]], *, timeout_s: float = 10.0,
                 resend_s: float = 0.2, bind_host: str = "127.0.0.1", key: bytes | None = None) -> None:
        self.key = _check_key(key)
        if not participants:
            raise ValueError("LockstepCoordinator needs at least one participant")
        if not (timeout_s > 0 and resend_s > 0):
            raise ValueError("timeout_s and resend_s must be > 0")
        self.participants = [(str(h), int(p)) for h, p in participants]
        self.timeout_s = float(timeout_s)
        self.resend_s = float(resend_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind_host, 0))
        self.sock.setblocking(False)
        self.seq = 0
        self.resends = 0
        self.stray = 0
        #: last DONE per participant
        self.last_done: dict[tuple[str, int], Done] = {}

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "LockstepCoordinator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def step(self, n_steps: int = 1) -> dict[tuple[str, int], Done]:
        """Grant ``n_steps`` physics steps to every participant; wait for all DONE.

        Returns the DONE of each participant. Raises :class:`LockstepTimeout`
        (naming the missing participants) after ``timeout_s``.
        """
        self.seq = (self.seq + 1) % 2**32
        seq = self.seq
        grant = encode_grant(seq, n_steps, self.key)
        pending = set(self.participants)
        for addr in pending:
            self.sock.sendto(grant, addr)
        t0 = time.monotonic()
        last_send = t0
        while pending:
            now = time.monotonic()
            if now - t0 > self.timeout_s:
                raise LockstepTimeout(f"lockstep grant {seq} ({n_steps} steps): no DONE from "
                                      f"{sorted(pending)} within {self.timeout_s} s")
            if now - last_send > self.resend_s:
                for addr in pending:
                    self.sock.sendto(grant, addr)
                self.resends += 1
                last_send = now
            wait = max(0.0, min(self.resend_s - (now - last_send), self.timeout_s - (now - t0)))
            r, _, _ = select.select([self.sock], [], [], wait)
            if not r:
                continue
            while True:
                try:
                    data, addr = self.sock.recvfrom(2048)
                except BlockingIOError:
                    break
                msg = decode(data, self.key)
                if isinstance(msg, Done) and msg.seq == seq and addr in pending:
                    pending.discard(addr)
                    self.last_done[addr] = msg
                else:
                    self.stray += 1
        return {a: self.last_done[a] for a in self.participants}


class RealtimeClock:
    """Wall clock times a speed factor: how many physics steps are due now.

    ``steps_due(now)`` returns the steps to run so that simulated time follows
    ``speed * (wall - start)``; at most ``max_catchup_steps`` at once (a stalled
    process then lags instead of bursting), counted in ``lagged_steps``.
    """

    def __init__(self, dt_s: float, speed: float = 1.0, *, max_catchup_steps: int = 50,
                 now_s: float | None = None) -> None:
        if not (dt_s > 0 and speed > 0):
            raise ValueError(f"dt_s ({dt_s}) and speed ({speed}) must be > 0")
        self.dt_s = float(dt_s)
        self.speed = float(speed)
        self.max_catchup_steps = int(max_catchup_steps)
        self.start_s = time.monotonic() if now_s is None else float(now_s)
        self.steps_done = 0
        self.lagged_steps = 0

    def steps_due(self, now_s: float | None = None) -> int:
        now = time.monotonic() if now_s is None else now_s
        target = int((now - self.start_s) * self.speed / self.dt_s)
        due = target - self.steps_done
        if due > self.max_catchup_steps:
            self.lagged_steps += due - self.max_catchup_steps
            # drop the backlog: shift the start so that we do not burst later
            self.start_s += (due - self.max_catchup_steps) * self.dt_s / self.speed
            due = self.max_catchup_steps
        return max(0, due)

    def advance(self, n_steps: int) -> None:
        self.steps_done += n_steps

    def seconds_to_next_step(self, now_s: float | None = None) -> float:
        now = time.monotonic() if now_s is None else now_s
        t_next = self.start_s + (self.steps_done + 1) * self.dt_s / self.speed
        return max(0.0, t_next - now)
