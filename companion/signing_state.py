"""MAVLink 2 signing timestamps persisted across restarts (MAVLink signing spec, "Timestamp").

The spec requires a system to keep its signing timestamp across reboots, so that frames
captured before a restart cannot be replayed after it (issue 13 row 14: a signed command
replayed 11 s after the autopilot restarted was accepted, because a fresh
:class:`companion.signing.SignatureGate` accepts any new stream less than a minute old).

State file (JSON, next to the key: ``<key>.state``, mode 0600, written atomically: temp
file + rename, fsynced at exit)::

    {"version": 1, "timestamp": <gate clock, 10 us ticks since 2015>,
     "streams": [[link_id, src_system, src_component, last_timestamp], ...]}

On start the gate's clock is ``max(stored, now)``, every stored stream keeps its last
timestamp, and a new stream must be newer than the stored clock (``SignatureGate.restart_floor``),
so a frame older than the stored timestamp is refused ("replay") after the restart. The file is written at
most every :data:`SAVE_EVERY_S` wall seconds while running (atomic rename, no fsync: the page cache
survives a SIGKILL of the process) plus at exit (fsynced): a SIGKILL loses at most
the streams' last ``SAVE_EVERY_S`` s (a replay of those frames stays possible for a minute;
stated limit). A missing file starts empty; a corrupt one is refused (ValueError naming it).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.recorder import fsync_dir
from companion.signing import KEY_FILE_MODE, SignatureGate

#: Most wall seconds between two saves while running (plus one at exit), s.
SAVE_EVERY_S: float = 1.0
#: Most streams kept in the file (newest timestamps first).
MAX_STREAMS: int = 256
STATE_VERSION: int = 1
#: In-place running saves: one page, written by a single pwrite at offset 0, bytes.
SLOT_BYTES: int = 4096


@dataclass
class StoredSigning:
    """What a state file holds: the gate clock and each stream's last timestamp (10 us ticks)."""
    timestamp: int = 0
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)


def state_path_for(key_path: Path | str) -> Path:
    """Default state file of a key file: ``<key>.state`` in the same folder."""
    p = Path(key_path)
    return p.with_name(p.name + ".state")


def encode_state(gate: SignatureGate) -> str:
    """The JSON text of a gate's clock and streams (newest :data:`MAX_STREAMS` streams)."""
    streams = sorted(gate.stream_timestamps.items(), key=lambda kv: -kv[1])[:MAX_STREAMS]
    return json.dumps({"version": STATE_VERSION, "timestamp": int(gate.timestamp),
                       "streams": [[*k, int(v)] for k, v in streams]})


def decode_state(text: str, source: str = "signing state") -> StoredSigning:
    """Parse a state file's text; ValueError naming ``source`` when it is malformed."""
    try:
        d = json.loads(text)
        if d.get("version") != STATE_VERSION:
            raise ValueError(f"version {d.get('version')!r}, expected {STATE_VERSION}")
        ts = int(d["timestamp"])
        streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in d["streams"]}
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{source}: malformed signing state ({exc})") from None
    if ts < 0 or any(t < 0 for t in streams.values()):
        raise ValueError(f"{source}: negative signing timestamp")
    return StoredSigning(ts, streams)


class SigningStateFile:
    """Load / save one gate's signing state at ``path`` (atomic, 0600, rate-limited saves).

    :meth:`maybe_save` is called from the autopilot's physics / receive loop. At most every
    ``every_s`` wall seconds it writes a snapshot synchronously, in place: the JSON text padded
    with spaces to one :data:`SLOT_BYTES` page, written by a single ``pwrite`` at offset 0 of the
    open state file (no open, rename or fsync per save). A one-page write completes or does not
    happen when the process is killed, and the page cache keeps it through a SIGKILL, the failure
    the state guards against (an autopilot restart). The first running save, and any snapshot
    longer than a page, go through the atomic path instead (temp file + rename). Only an OS crash or
    a power cut can lose running saves; the exit save (:meth:`save`) is atomic and fsyncs the file
    and its folder.

    Measured (issue 13, signing overhead; ext4, load about 19): temp + rename per save 814 us
    median wall (p99 16 ms, 229 us CPU); the in-place page 4 us (p99 43 us, 5 us CPU). Session 7's
    background writer with an fsync per save was 4-5 % of each SITL's py-spy samples.
    """

    def __init__(self, path: Path | str, every_s: float = SAVE_EVERY_S) -> None:
        self.path = Path(path)
        self.every_s = float(every_s)
        self._last_save = time.monotonic()
        #: snapshots written (by either path)
        self.saves = 0
        #: running saves that failed (OSError: e.g. a full disk; the exit save retries)
        self.save_errors = 0
        self._closed = False
        #: the open state file for in-place running saves (None until the first running save)
        self._fd: int | None = None

    def load(self) -> StoredSigning:
        if not self.path.is_file():
            return StoredSigning()
        return decode_state(self.path.read_text(encoding="utf-8"), source=str(self.path))

    @staticmethod
    def restore(gate: SignatureGate | None, stored: StoredSigning) -> None:
        """Gate clock = max(its own, stored); stored streams keep their last timestamps."""
        if gate is None:
            return
        gate.timestamp = max(int(gate.timestamp), stored.timestamp)
        gate.restart_floor = max(gate.restart_floor, stored.timestamp)
        for k, t in stored.streams.items():
            gate.stream_timestamps[k] = max(t, gate.stream_timestamps.get(k, 0))

    def _write(self, data: bytes, *, durable: bool) -> None:
        """Temp file in the same folder, then rename (never half-written); ``durable``: fsync the
        file before and the folder after the rename."""
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, KEY_FILE_MODE)
        try:
            try:
                os.write(fd, data)
                if durable:
                    os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except OSError:
            tmp.unlink(missing_ok=True)
            raise
        if durable:
            fsync_dir(self.path.parent)
        self.saves += 1

    def save(self, gate: SignatureGate | None) -> None:
        """Write the state now, durably (the exit save); later :meth:`maybe_save` calls do nothing."""
        if gate is None:
            return
        self._closed = True
        self._close_fd()
        self._write(encode_state(gate).encode("utf-8"), durable=True)
        self._last_save = time.monotonic()

    def maybe_save(self, gate: SignatureGate | None) -> None:
        """If the last save is more than ``every_s`` wall seconds old, write a snapshot now (in
        place, one page; not fsynced); an OSError is counted in :attr:`save_errors`, never raised."""
        if gate is None or self._closed or time.monotonic() - self._last_save < self.every_s:
            return
        self._last_save = time.monotonic()
        data = encode_state(gate).encode("utf-8")
        try:
            if self._fd is not None and len(data) <= SLOT_BYTES:
                os.pwrite(self._fd, data.ljust(SLOT_BYTES, b" "), 0)
                self.saves += 1
                return
            self._close_fd()
            # atomic path: a file of exactly one page (or the longer text), then keep it open
            self._write(data.ljust(SLOT_BYTES, b" "), durable=False)
            if len(data) <= SLOT_BYTES:
                self._fd = os.open(self.path, os.O_WRONLY)
        except OSError:   # a full disk must not stop the physics; the exit save retries
            self.save_errors += 1

    def _close_fd(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None
