"""Per-cycle message inbox (pure: threading only, no zenoh).

Subscription callbacks (zenoh's threads) :meth:`CycleInbox.put` validated messages
keyed by ``(kind, cycle)`` and sender; the process's main thread
:meth:`CycleInbox.wait` s until every expected sender has delivered (the expected
set is re-evaluated on every wake-up, so a sender whose liveliness token
disappears stops being waited for: :meth:`wake` is called on presence changes).

Lockstep cannot deadlock on the inbox (issue 11 item 3, issue 13 items 5 and 6):

* a payload whose body the receiver rejected but whose header it could read (and whose
  header sender matches its key) is :meth:`reject` ed: the sender counts as *arrived,
  rejected* - delivered but absent - and is not waited for;
* ``finished_by``: the inbox kind of the sender's DONE (e.g. ``"done:muav"``). The DONE lists
  the kinds its sender published in the cycle (``sent_kinds``); a kind it does not list will
  not come (the sender skipped it): absent, not waited for. A listed kind is waited for even
  if the DONE came first (Zenoh keeps no order between keys: measured, 620 of 3000 DONEs
  overtook data published before them on other keys of the same session);
* every wait is bounded (``timeout_s``) and says who is missing (:class:`WaitOutcome`);
* at most :data:`MAX_CYCLES_AHEAD` future cycles are kept (beyond: dropped and counted) and at
  most :data:`MAX_SENDERS_PER_ENTRY` senders per ``(kind, cycle)``, so an insider publishing
  for 50 000 future cycles cannot grow the memory of its receivers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

#: Most cycles ahead of the current one (the floor of :meth:`CycleInbox.forget_before`) that are
#: kept. In lockstep a peer is at most one cycle ahead (TICK(k+1) needs everyone's DONE(k)).
MAX_CYCLES_AHEAD: int = 8
#: Most senders per (kind, cycle) entry (a mission has at most 64 UAVs, launcher.MAX_UAVS).
MAX_SENDERS_PER_ENTRY: int = 256


class _Rejected:
    """Marker of an arrived-but-rejected message."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "REJECTED"


REJECTED = _Rejected()


@dataclass(frozen=True)
class WaitOutcome:
    """What one wait got. ``messages``: valid messages by sender. ``complete``: every expected
    sender delivered, was rejected, or finished the cycle without it (nothing is still coming).
    ``missing``: expected senders of which nothing is known (non-empty only when the wait timed
    out or was stopped). ``rejected`` / ``skipped``: expected senders that are absent because
    their payload was rejected / because they announced the end of the cycle without it."""

    kind: str
    cycle: int
    messages: dict[int, object]
    complete: bool
    missing: frozenset[int] = frozenset()
    rejected: frozenset[int] = frozenset()
    skipped: frozenset[int] = frozenset()
    timed_out: bool = False
    waited_s: float = 0.0


@dataclass
class InboxCounters:
    """Counted drops of the inbox (they reach the process record's ``mesh`` counters)."""

    late: int = 0               #: messages of cycles already forgotten
    future_dropped: int = 0     #: messages more than MAX_CYCLES_AHEAD cycles ahead
    crowd_dropped: int = 0      #: messages beyond MAX_SENDERS_PER_ENTRY senders of one (kind, cycle)
    rejected: int = 0           #: arrived-but-rejected marks
    by_kind: dict[str, int] = field(default_factory=dict)   #: future + crowd drops per kind

    def as_dict(self) -> dict:
        return {"late": self.late, "future_dropped": self.future_dropped, "crowd_dropped": self.crowd_dropped,
                "rejected": self.rejected, "dropped_by_kind": dict(self.by_kind)}


class CycleInbox:
    def __init__(self, max_cycles_ahead: int = MAX_CYCLES_AHEAD,
                 max_senders: int = MAX_SENDERS_PER_ENTRY) -> None:
        if max_cycles_ahead < 1 or max_senders < 1:
            raise ValueError("max_cycles_ahead and max_senders must be >= 1")
        self._cond = threading.Condition()
        self._data: dict[tuple[str, int], dict[int, object]] = {}
        self._floor = 0
        self.max_cycles_ahead = int(max_cycles_ahead)
        self.max_senders = int(max_senders)
        self.counters = InboxCounters()
        self._newest: dict[str, int] = {}   # kind -> highest cycle offered (stored or dropped as future)

    def newest_offered(self, kind: str) -> int | None:
        """Highest cycle of a validated ``kind`` message offered to :meth:`put`, stored or dropped as
        too far ahead (a realtime process that fell behind uses it to skip to the present)."""
        with self._cond:
            return self._newest.get(kind)

    @property
    def late(self) -> int:
        return self.counters.late

    def _store(self, kind: str, cycle: int, sender: int, item) -> bool:
        c = self.counters
        if (kind, cycle) not in self._data and cycle < self._floor:
            c.late += 1
            return False
        if cycle > self._floor + self.max_cycles_ahead:
            c.future_dropped += 1
            c.by_kind[kind] = c.by_kind.get(kind, 0) + 1
            return False
        entry = self._data.setdefault((kind, cycle), {})
        if sender not in entry and len(entry) >= self.max_senders:
            c.crowd_dropped += 1
            c.by_kind[kind] = c.by_kind.get(kind, 0) + 1
            return False
        if item is REJECTED and sender in entry:
            return False            # a valid copy (or an earlier mark) stays
        entry[sender] = item
        self._cond.notify_all()
        return True

    def put(self, kind: str, cycle: int, sender: int, msg) -> bool:
        """Store a validated message; False (and counted) if it was dropped by the bounds."""
        with self._cond:
            if int(cycle) > self._newest.get(kind, -1):
                self._newest[kind] = int(cycle)
            return self._store(kind, int(cycle), int(sender), msg)

    def reject(self, kind: str, cycle: int, sender: int) -> bool:
        """Mark ``sender``'s (kind, cycle) message as arrived-but-rejected (same bounds as put)."""
        with self._cond:
            ok = self._store(kind, int(cycle), int(sender), REJECTED)
            if ok:
                self.counters.rejected += 1
            return ok

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def get(self, kind: str, cycle: int) -> dict[int, object]:
        with self._cond:
            return {s: m for s, m in self._data.get((kind, cycle), {}).items() if m is not REJECTED}

    def entries(self) -> int:
        """Number of stored messages and marks (memory bound tests)."""
        with self._cond:
            return sum(len(v) for v in self._data.values())

    def wait_outcome(self, kind: str, cycle: int, expected: Callable[[], set[int]], timeout_s: float,
                     stop: Callable[[], bool] | None = None, finished_by: str | None = None) -> WaitOutcome:
        """Wait (at most ``timeout_s`` wall s) until every id of ``expected()`` delivered, was
        rejected, or - with ``finished_by`` - its sender's DONE of this cycle is in (an empty
        expected set is complete at once)."""
        t0 = time.monotonic()
        end = t0 + max(float(timeout_s), 0.0)
        with self._cond:
            while True:
                got = self._data.get((kind, cycle), {})
                want = set(expected())
                finished = ({s for s, m in self._data.get((finished_by, cycle), {}).items()
                             if m is not REJECTED and kind not in getattr(m, "sent_kinds", ())}
                            if finished_by else set())
                rejected = {s for s in want if got.get(s) is REJECTED}
                skipped = (want - set(got)) & finished if finished_by else set()
                missing = want - set(got) - skipped
                left = end - time.monotonic()
                stopped = stop is not None and stop()
                if not missing or left <= 0 or stopped:
                    msgs = {s: m for s, m in got.items() if m is not REJECTED}
                    return WaitOutcome(kind, cycle, msgs, not missing, frozenset(missing), frozenset(rejected),
                                       frozenset(skipped), bool(missing) and not stopped,
                                       time.monotonic() - t0)
                self._cond.wait(min(left, 0.05))

    def wait(self, kind: str, cycle: int, expected: Callable[[], set[int]], timeout_s: float,
             stop: Callable[[], bool] | None = None, finished_by: str | None = None
             ) -> tuple[dict[int, object], bool]:
        """``(valid messages by sender, complete)`` of :meth:`wait_outcome`."""
        o = self.wait_outcome(kind, cycle, expected, timeout_s, stop, finished_by)
        return o.messages, o.complete

    def forget_before(self, cycle: int) -> None:
        with self._cond:
            self._floor = int(cycle)
            for k in [k for k in self._data if k[1] < cycle]:
                del self._data[k]
