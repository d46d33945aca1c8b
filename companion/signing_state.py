"""MAVLink 2 signing timestamps persisted across restarts (MAVLink signing spec, "Timestamp").

The spec requires a system to keep its signing timestamp across reboots, so that frames
captured before a restart cannot be replayed after it (issue 13 row 14: a signed command
replayed 11 s after the autopilot restarted was accepted, because a fresh
:class:`companion.signing.SignatureGate` accepts any new stream less than a minute old).

State file (JSON, next to the key: ``<key>.state``, mode 0600, written atomically: temp
file + fsync + rename)::

    {"version": 1, "timestamp": <gate clock, 10 us ticks since 2015>,
     "streams": [[link_id, src_system, src_component, last_timestamp], ...]}

On start the gate's clock is ``max(stored, now)``, every stored stream keeps its last
timestamp, and a new stream must be newer than the stored clock (``SignatureGate.restart_floor``),
so a frame older than the stored timestamp is refused ("replay") after the restart. The file is written at
most every :data:`SAVE_EVERY_S` wall seconds while running (by a background thread, off the
physics / receive loop) plus at exit (synchronously): a SIGKILL loses at most
the streams' last ``SAVE_EVERY_S`` s (a replay of those frames stays possible for a minute;
stated limit). A missing file starts empty; a corrupt one is refused (ValueError naming it).
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.signing import KEY_FILE_MODE, SignatureGate

#: Most wall seconds between two saves while running (plus one at exit), s.
SAVE_EVERY_S: float = 1.0
#: Most streams kept in the file (newest timestamps first).
MAX_STREAMS: int = 256
STATE_VERSION: int = 1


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

    :meth:`maybe_save` is called from the autopilot's physics / receive loop: it only takes a
    snapshot of the gate (:func:`encode_state`, microseconds) and hands it to a background writer
    thread, which does the write + fsync + rename (an fsync every second on the loop thread was
    13-15 % of the SITL's samples and a latency stall, issue 13). The writer keeps only the newest
    snapshot; a snapshot older than one already written is never written over it. :meth:`save`
    (the exit save) writes synchronously, after the pending snapshot, and stops the writer.
    """

    def __init__(self, path: Path | str, every_s: float = SAVE_EVERY_S) -> None:
        self.path = Path(path)
        self.every_s = float(every_s)
        self._last_save = time.monotonic()
        #: snapshots written (by either path)
        self.saves = 0
        #: background writes that failed (OSError: e.g. a full disk; the exit save retries)
        self.save_errors = 0
        self._cv = threading.Condition()
        self._pending: tuple[int, str] | None = None
        self._busy = False
        self._seq = 0
        self._written_seq = 0
        self._write_lock = threading.Lock()
        self._writer: threading.Thread | None = None
        self._closed = False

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

    def _write(self, seq: int, text: str) -> None:
        """Temp file in the same folder, fsync, rename (never half-written); skipped if a newer
        snapshot is already on disk."""
        with self._write_lock:
            if seq <= self._written_seq:
                return
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, KEY_FILE_MODE)
            try:
                os.write(fd, text.encode("utf-8"))
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
            self._written_seq = seq
            self.saves += 1

    def _snapshot(self, gate: SignatureGate) -> tuple[int, str]:
        self._seq += 1
        return self._seq, encode_state(gate)

    def save(self, gate: SignatureGate | None) -> None:
        """Write the state now, synchronously (the exit save); stops the background writer first."""
        if gate is None:
            return
        self.close()
        self._write(*self._snapshot(gate))
        self._last_save = time.monotonic()

    def maybe_save(self, gate: SignatureGate | None) -> None:
        """If the last save is more than ``every_s`` wall seconds old, queue a snapshot for the
        background writer (non-blocking)."""
        if gate is None or self._closed or time.monotonic() - self._last_save < self.every_s:
            return
        snap = self._snapshot(gate)
        self._last_save = time.monotonic()
        with self._cv:
            self._pending = snap
            if self._writer is None:
                self._writer = threading.Thread(target=self._run_writer, name="signing-state", daemon=True)
                self._writer.start()
            self._cv.notify()

    def _run_writer(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._pending is None:
                    return
                snap, self._pending, self._busy = self._pending, None, True
            try:
                self._write(*snap)
            except OSError:   # a full disk must not stop the physics; the exit save retries
                self.save_errors += 1
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait (at most ``timeout_s``) until the queued snapshot is written; True if it was."""
        end = time.monotonic() + timeout_s
        with self._cv:
            while self._pending is not None or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, then stop the background writer (bounded wait)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            w = self._writer
        if w is not None:
            w.join(timeout_s)
