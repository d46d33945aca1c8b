"""Telemetry stream rates per link, as ArduPilot keeps them (one rate table per channel).

Pure bookkeeping, no sockets, no pymavlink. A *link* is whatever the process uses to
tell peers apart (the UDP ``(host, port)`` of the peer); ``None`` is the default link:
addresses given with ``--out``, and in-process callers that name no link.

Each link owns a copy of a stream scheduler (``sitl.mavlink_surface.StreamScheduler``:
``interval_us``, ``next_us``, ``due(now_us)``, ``set_rate_hz``, ``set_interval_us``)
and its own SET_MESSAGE_INTERVAL overrides. A new link starts as a copy of the
default link at the moment it is first heard (so ``--param SR_*`` at start-up applies
to everyone); from then on REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL and a PARAM_SET of
an ``SR_*`` parameter sent *by that link* change only that link's rates.

Deviation from ArduPilot: ArduPilot's rates are per serial/UDP channel (all peers of
one UDP port share the SRn_* of that port); here every peer of the one UDP port is its
own link, which is what a companion next to a ground station needs.
"""

from __future__ import annotations

import copy
from typing import Hashable

#: Most links with their own rate table (beyond: the oldest is forgotten; the process
#: keeps at most this many peers too, see ``sitl.autopilot.MAX_PEERS``).
MAX_LINKS: int = 16


class LinkRates:
    """The default link's scheduler plus one scheduler and override table per known link."""

    def __init__(self, default_scheduler) -> None:
        self.default = default_scheduler
        #: message name -> override interval (us, -1 off) of the default link
        self.default_overrides: dict[str, int] = {}
        self._sched: dict[Hashable, object] = {}
        self._over: dict[Hashable, dict[str, int]] = {}

    def __contains__(self, link: Hashable) -> bool:
        return link in self._sched

    def __len__(self) -> int:
        return len(self._sched)

    def links(self) -> list[Hashable]:
        """Known links (not the default), in the order they were first heard."""
        return list(self._sched)

    def touch(self, link: Hashable | None) -> None:
        """Give ``link`` its own rate table (a copy of the default link's) if it has none."""
        if link is None or link in self._sched:
            return
        if len(self._sched) >= MAX_LINKS:
            self.forget(next(iter(self._sched)))
        self._sched[link] = copy.deepcopy(self.default)
        self._over[link] = dict(self.default_overrides)

    def forget(self, link: Hashable) -> None:
        """Drop a link's table (the process evicted that peer)."""
        self._sched.pop(link, None)
        self._over.pop(link, None)

    def scheduler(self, link: Hashable | None):
        """The scheduler of ``link`` (the default one for ``None`` or an unknown link)."""
        return self._sched.get(link, self.default) if link is not None else self.default

    def overrides(self, link: Hashable | None) -> dict[str, int]:
        """The SET_MESSAGE_INTERVAL overrides of ``link`` (mutable; default link for None/unknown)."""
        if link is None or link not in self._over:
            return self.default_overrides
        return self._over[link]

    def due(self, now_us: int) -> dict[Hashable | None, list[str]]:
        """Message names due now, per link (``None``: the default link); empty lists left out.

        Called every physics step: a scheduler is asked only once its earliest stream is due
        (``_earliest_us``, the scheduler's own shortcut), and no dict is built when nothing is.
        """
        out = None
        d = self.default
        if now_us >= d._earliest_us:
            names = d.due(now_us)
            if names:
                out = {None: names}
        for link, s in self._sched.items():
            if now_us >= s._earliest_us:
                names = s.due(now_us)
                if names:
                    if out is None:
                        out = {}
                    out[link] = names
        return out if out is not None else {}
