"""Crash-consistent process records (issue 13 item 8, issue 11 item 4): pure file I/O, no mesh.

A mission process (world, MUAV, companion) keeps its per-cycle rows as ``{field: [value per
cycle]}`` lists. :class:`ChunkedRecord` writes them to the run folder as it goes:

* ``<name>.part<NNNN>.npz``: rows ``[N * i, N * (i + 1))`` (``N = chunk_rows``), one file per
  chunk, written to a temporary file in the same folder and renamed (atomic on POSIX): a
  SIGKILL loses at most the rows after the last whole chunk, never a half-written file;
* ``<name>.events.jsonl``: one JSON event per line, written and flushed as it is appended
  (a killed process loses at most a line being written; :func:`read_events` skips a torn
  last line);
* on a normal stop, :meth:`ChunkedRecord.close`: ``<name>.npz`` (every row plus extra arrays)
  then ``<name>.json`` (the summary plus ``"record": {"complete": true, "rows": T, ...}``),
  both atomic, then the parts are removed. ``<name>.json`` is the completion marker.

:func:`load_part` reads a record back whatever state the process left it in and says whether it
is ``complete``, ``partial`` (parts only: the process died) or ``missing``.

A full disk (``ENOSPC`` / ``EDQUOT``) raises :class:`DiskFull` naming the file; the temporary file
is removed, so what is on disk stays valid.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: Rows (mission cycles) per chunk file by default: 20 cycles = 10 s of mission at dt = 0.5 s.
DEFAULT_CHUNK_ROWS: int = 20
#: Record states of :func:`load_part` / ``summary.json`` ``parts``.
COMPLETE, PARTIAL, MISSING = "complete", "partial", "missing"
_PART_RE = re.compile(r"\.part(\d{4,})\.npz$")
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


class DiskFull(OSError):
    """The file system is full: ``path`` was not written (nothing half-written is left)."""

    def __init__(self, path: Path, exc: OSError) -> None:
        super().__init__(exc.errno, f"disk full writing {path}: {exc.strerror}")
        self.path = Path(path)


def fsync_dir(d: Path) -> None:
    """fsync a folder so a rename inside it is durable (best effort: not every OS allows it)."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write, *, fsync: bool = True) -> Path:
    """Write ``path`` through ``write(fileobj)`` (binary) into a temporary file of the same folder,
    then rename it over ``path``: readers see the old file or the whole new one, never a part.
    Raises :class:`DiskFull` on ENOSPC / EDQUOT (the temporary file removed), other ``OSError`` as is."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, p)
    except OSError as exc:
        _unlink(tmp)
        if exc.errno in _DISK_FULL:
            raise DiskFull(p, exc) from exc
        raise
    except BaseException:
        _unlink(tmp)
        raise
    if fsync:
        fsync_dir(p.parent)
    return p


def atomic_write_text(path: str | Path, text: str, *, fsync: bool = True) -> Path:
    """:func:`atomic_write` of UTF-8 text (``summary.json``, ``mission.json``, ``<name>.json``)."""
    data = text.encode("utf-8")
    return atomic_write(path, lambda fh: fh.write(data), fsync=fsync)


def atomic_savez(path: str | Path, arrays: dict, *, compressed: bool = False, fsync: bool = True) -> Path:
    """:func:`atomic_write` of an ``.npz`` of ``arrays`` (``np.savez`` / ``np.savez_compressed``)."""
    save = np.savez_compressed if compressed else np.savez
    return atomic_write(path, lambda fh: save(fh, **arrays), fsync=fsync)


def _unlink(p) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


def rows_to_arrays(rows: dict[str, list], start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
    """``{field: array [stop - start, ...]}`` of rows ``[start, stop)``. Fields cut short by a stop in
    the middle of a cycle are cut to the shortest field (every array has the same row count)."""
    n = min((len(v) for v in rows.values()), default=0)
    stop = n if stop is None else min(stop, n)
    return {k: np.asarray(v[start:stop]) for k, v in rows.items()}


def row_count(rows: dict[str, list]) -> int:
    """Whole rows in ``rows`` (the shortest field)."""
    return min((len(v) for v in rows.values()), default=0)


class EventLog(list):
    """A list of event dicts that also appends each event as one flushed JSON line to ``path``
    (None: an ordinary list). A write error is logged once and the in-memory list goes on."""

    def __init__(self, path: Path | None = None) -> None:
        super().__init__()
        self._fh = None
        self.write_error: str | None = None
        if path is not None:
            self._fh = open(path, "a", encoding="utf-8")

    def append(self, event: dict) -> None:  # type: ignore[override]
        super().append(event)
        if self._fh is None:
            return
        try:
            self._fh.write(json.dumps(event, default=_jsonable) + "\n")
            self._fh.flush()
        except OSError as exc:
            self.write_error = str(exc)
            log.error("event log: %s (events are kept in memory only)", exc)
            self._close()

    def extend(self, events) -> None:  # type: ignore[override]
        for e in events:
            self.append(e)

    def _close(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                pass
            self._fh = None

    def close(self) -> None:
        self._close()


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return float(o) if isinstance(o, (int, float)) else str(o)


class ChunkedRecord:
    """The incremental record ``<dir>/<name>.*`` of one process (see the module docstring).

    ``flush(rows)`` after each cycle writes every whole chunk not yet written (cheap when there is
    none); ``close(rows, summary, arrays)`` writes the final record. ``directory`` None: a no-op
    record (a process started without ``--run-dir``)."""

    def __init__(self, directory: str | Path | None, name: str, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> None:
        if chunk_rows < 1:
            raise ValueError(f"chunk_rows {chunk_rows} must be >= 1")
        self.dir = Path(directory) if directory is not None else None
        self.name = name
        self.chunk_rows = int(chunk_rows)
        self.rows_written = 0           #: rows in part files so far
        self.parts: list[Path] = []
        self.closed = False
        self.events = EventLog(None)
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)
            self.events = EventLog(self.dir / f"{name}.events.jsonl")

    def part_path(self, i: int) -> Path:
        return self.dir / f"{self.name}.part{i:04d}.npz"

    def flush(self, rows: dict[str, list]) -> int:
        """Write each whole chunk of ``rows`` not yet on disk; returns how many were written."""
        if self.dir is None or self.closed:
            return 0
        n, wrote = row_count(rows), 0
        while n - self.rows_written >= self.chunk_rows:
            a, b = self.rows_written, self.rows_written + self.chunk_rows
            p = atomic_savez(self.part_path(len(self.parts)), rows_to_arrays(rows, a, b))
            self.parts.append(p)
            self.rows_written = b
            wrote += 1
        return wrote

    def close(self, rows: dict[str, list], summary: dict, arrays: dict | None = None) -> Path | None:
        """The final record: ``<name>.npz`` (all whole rows + ``arrays``) and ``<name>.json``
        (``summary`` + ``record``), atomically, then the parts go. Returns the json path."""
        if self.dir is None or self.closed:
            return None
        self.events.close()
        full = rows_to_arrays(rows)
        n = row_count(rows)
        atomic_savez(self.dir / f"{self.name}.npz", {**full, **{k: np.asarray(v) for k, v in (arrays or {}).items()}})
        meta = {**summary, "record": {"complete": True, "rows": n, "chunk_rows": self.chunk_rows,
                                      "parts_written": len(self.parts)}}
        js = atomic_write_text(self.dir / f"{self.name}.json", json.dumps(meta, indent=1, default=_jsonable))
        for p in self.parts:
            _unlink(p)
        self.closed = True
        return js


def part_files(directory: str | Path, name: str) -> list[Path]:
    """The chunk files of ``name`` in chunk order (temporary files excluded)."""
    d = Path(directory)
    found = []
    for p in d.glob(f"{name}.part*.npz"):
        m = _PART_RE.search(p.name)
        if m and p.name.startswith(f"{name}.part"):
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def read_events(path: str | Path) -> list[dict]:
    """The events of a ``.events.jsonl`` (a torn last line, from a kill mid-write, is skipped)."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(e, dict):
            out.append(e)
    return out


@dataclass(frozen=True)
class LoadedPart:
    """A process record read back: ``state`` complete / partial / missing, ``arrays`` (rows over
    cycles, plus the extra arrays of a complete record), ``meta`` (its json; for a partial
    record ``{"events": [...]}`` from the event log)."""

    state: str
    arrays: dict
    meta: dict

    @property
    def rows(self) -> int:
        t = self.arrays.get("time_s")
        return 0 if t is None else len(t)


def _npz(p: Path) -> dict:
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_part(directory: str | Path, name: str) -> LoadedPart:
    """Read ``<directory>/<name>`` back: the complete record when ``<name>.json`` marks it so,
    else the concatenated chunks (``partial``), else ``missing``. An unreadable chunk ends the
    partial record there (later chunks cannot follow a gap)."""
    d = Path(directory)
    js, npz = d / f"{name}.json", d / f"{name}.npz"
    meta = {}
    if js.exists():
        try:
            meta = json.loads(js.read_text())
        except (OSError, json.JSONDecodeError):
            meta = {}
    if meta.get("record", {}).get("complete") and npz.exists():
        return LoadedPart(COMPLETE, _npz(npz), meta)
    if npz.exists() and meta and "record" not in meta:     # a record of the old format (one .npz + .json)
        return LoadedPart(COMPLETE, _npz(npz), meta)
    chunks = []
    for p in part_files(d, name):
        try:
            chunks.append(_npz(p))
        except Exception as exc:  # noqa: BLE001  (OSError, zipfile.BadZipFile, ValueError, EOFError)
            log.warning("%s: unreadable chunk (%s): the partial record ends before it", p, exc)
            break
    events = read_events(d / f"{name}.events.jsonl")
    if not chunks:
        state = PARTIAL if events else MISSING
        return LoadedPart(state, {}, {"events": events} if events else {})
    keys = set(chunks[0])
    arrays = {k: np.concatenate([c[k] for c in chunks if k in c]) for k in keys}
    return LoadedPart(PARTIAL, arrays, {"events": events})


class FrameLog:
    """An append-only log of whole records (the ``.tlog``: 8-byte time stamp + one MAVLink frame):
    records are buffered in memory and written in whole-record batches; a failed write (a full
    disk) truncates the file back to the last whole batch, logs one error and stops logging, so
    the file never ends in a cut frame. It never raises after opening (a log must not stop a
    flight): ``error`` says why it stopped."""

    def __init__(self, path: str | Path, flush_bytes: int = 8192) -> None:
        self.path = Path(path)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._buf = bytearray()
        self.flush_bytes = int(flush_bytes)
        self.good_bytes = 0             #: bytes on disk, all whole records
        self.error: str | None = None

    def write(self, record: bytes) -> None:
        if self._fd is None:
            return
        self._buf += record
        if len(self._buf) >= self.flush_bytes:
            self.flush()

    def flush(self) -> None:
        if self._fd is None or not self._buf:
            return
        data, view = bytes(self._buf), 0
        try:
            while view < len(data):
                n = os.write(self._fd, data[view:])
                if n <= 0:
                    raise OSError(errno.ENOSPC, "short write")
                view += n
        except OSError as exc:
            self.error = f"{self.path}: {exc.strerror or exc}"
            log.error("tlog stopped: %s (the file keeps its %d bytes of whole frames)", self.error, self.good_bytes)
            try:
                os.ftruncate(self._fd, self.good_bytes)
            except OSError:
                pass
            self._buf.clear()
            self._close_fd()
            return
        self.good_bytes += len(data)
        self._buf.clear()

    def _close_fd(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def close(self) -> None:
        self.flush()
        self._close_fd()
