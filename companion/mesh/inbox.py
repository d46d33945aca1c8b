"""Per-cycle message inbox (pure: threading only, no zenoh).

Subscription callbacks (zenoh's threads) :meth:`CycleInbox.put` validated messages
keyed by ``(kind, cycle)`` and sender; the process's main thread
:meth:`CycleInbox.wait` s until every expected sender has delivered (the expected
set is re-evaluated on every wake-up, so a sender whose liveliness token
disappears stops being waited for: :meth:`wake` is called on presence changes).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class CycleInbox:
    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._data: dict[tuple[str, int], dict[int, object]] = {}
        self.late = 0           #: messages of cycles already forgotten

    def put(self, kind: str, cycle: int, sender: int, msg) -> None:
        with self._cond:
            if (kind, cycle) not in self._data and cycle < getattr(self, "_floor", 0):
                self.late += 1
                return
            self._data.setdefault((kind, cycle), {})[sender] = msg
            self._cond.notify_all()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def get(self, kind: str, cycle: int) -> dict[int, object]:
        with self._cond:
            return dict(self._data.get((kind, cycle), {}))

    def wait(self, kind: str, cycle: int, expected: Callable[[], set[int]], timeout_s: float,
             stop: Callable[[], bool] | None = None) -> tuple[dict[int, object], bool]:
        """``(messages by sender, complete)``: complete when every id of ``expected()`` delivered
        (an empty expected set is complete once at least one message arrived or immediately if
        ``expected()`` is empty and stays so)."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                got = self._data.get((kind, cycle), {})
                want = expected()
                if want <= set(got):
                    return dict(got), True
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop()):
                    return dict(got), False
                self._cond.wait(min(left, 0.05))

    def forget_before(self, cycle: int) -> None:
        with self._cond:
            self._floor = cycle
            for k in [k for k in self._data if k[1] < cycle]:
                del self._data[k]
