"""Link impairments of a mission, wired per link (issue 8, item 1): names, seeds, chains.

Pure (numpy + :mod:`companion.faults`; no zenoh, no pymavlink). The scenario's ``[links]``
table (``companion.faults.parse_link_impairments``) names the links:

==================================  ===========================================================
``mavlink``                         every companion <-> autopilot MAVLink link, both directions
``mavlink.to_autopilot`` / ``mavlink.to_companion``   one direction (every UAV)
``mavlink.uav<ID>``                 UAV ``ID``'s link (both directions; ``.to_autopilot`` /
                                    ``.to_companion`` below it for one)
``zenoh.states``                    STATE of each companion to the MUAV and the other companions
``zenoh.reports``                   REPORTS of each companion to the MUAV
``zenoh.vfts``                      VFTS (now / ahead / plan) of the MUAV to each companion
``zenoh.obstacles``                 OBSTACLES of the MUAV to each companion
``zenoh.detections``                DETECTIONS (issue 14, label-free sensing: each companion's
                                    unlabelled CFAR list) to the MUAV
``zenoh.all``                       the Zenoh flows above that have no table of their own
``node.muav`` / ``node.uav<ID>``    every Zenoh link into or out of that node (the MUAV, the
                                    companion of UAV ``ID``), in series with the flow's
                                    impairment: a partition is a ``blackout_windows_s`` here
==================================  ===========================================================

The most specific name wins for MAVLink (``mavlink.uav3.to_autopilot`` >
``mavlink.uav3`` > ``mavlink.to_autopilot`` > ``mavlink``). Not impaired: the lockstep
clock (TICK / DONE: the simulation itself), the world's echo (on an aircraft it is the
radio's own measurement, not a network packet) and the world's view of the UAVs (the
referee sees the truth).

Each link direction between two nodes is its own :class:`companion.faults.LinkChannel`
with its own generator ``default_rng([seed, LINK_SEED_TAG, flow code, sender code,
receiver code, element])`` from the run's one seed: deterministic whatever the order in
which processes build their channels, and independent between links and UAVs.

Times are mission times (s): in lockstep a Zenoh packet of cycle ``k`` is submitted at
``t_k`` and used in the first cycle ``j`` with ``t_j >= `` its arrival time (a delayed
message arrives in a later cycle; zero delay: the same cycle, as without impairment).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import numpy as np

from companion import seeds
from companion.faults import Delivery, FaultEvent, LinkChannel, LinkImpairment

#: SeedSequence tag of link randomness (keeps it apart from the other users of the seed).
LINK_SEED_TAG: int = seeds.TAGS["link"]
#: the impaired Zenoh flows; a flow's seed code is its position + 1 (append only: the codes of the
#: older flows, hence their loss patterns, stay as they were)
ZENOH_FLOWS: tuple[str, ...] = ("states", "reports", "vfts", "obstacles", "detections")
MAVLINK_DIRECTIONS: tuple[str, ...] = ("to_autopilot", "to_companion")
_FLOW_CODE = {f"zenoh.{f}": i + 1 for i, f in enumerate(ZENOH_FLOWS)} | {"mavlink.to_autopilot": 11,
                                                                         "mavlink.to_companion": 12}
_NAME_RE = [
    re.compile(r"^mavlink$"), re.compile(r"^mavlink\.(to_autopilot|to_companion)$"),
    re.compile(r"^mavlink\.uav[0-9]+$"), re.compile(r"^mavlink\.uav[0-9]+\.(to_autopilot|to_companion)$"),
    re.compile(r"^zenoh\.(states|reports|vfts|obstacles|detections|all)$"),
    re.compile(r"^node\.(muav|uav[0-9]+)$"),
]
#: Code of the MUAV node in seeds (UAV nodes use their id).
MUAV_NODE_CODE: int = 0


def check_link_names(links: Mapping[str, LinkImpairment], where: str = "links") -> None:
    """ValueError naming every link name that is not one of the module docstring's."""
    bad = sorted(n for n in links if not any(r.match(n) for r in _NAME_RE))
    if bad:
        raise ValueError(f"{where}: unknown link name(s) {bad}; allowed: mavlink, mavlink.to_autopilot, "
                         "mavlink.to_companion, mavlink.uav<ID>[.to_autopilot|.to_companion], "
                         "zenoh.states, zenoh.reports, zenoh.vfts, zenoh.obstacles, zenoh.detections, zenoh.all, "
                         "node.muav, node.uav<ID>")
    names = set(links)
    if "mavlink" in names and any(n.startswith("mavlink.") for n in names):
        raise ValueError(f"{where}: 'mavlink' with keys and mavlink.* tables cannot be mixed "
                         "(use mavlink.to_autopilot and mavlink.to_companion)")


def node_name(node: str | int) -> str:
    """``"muav"`` or ``"uav<ID>"`` (an int is a UAV id)."""
    if isinstance(node, str):
        if node != "muav" and not re.match(r"^uav[0-9]+$", node):
            raise ValueError(f"node must be 'muav' or 'uav<ID>', got {node!r}")
        return node
    return f"uav{int(node)}"


def _node_code(node: str) -> int:
    return MUAV_NODE_CODE if node == "muav" else int(node[3:])


def link_rng(seed: int, flow: str, sender: str, receiver: str, element: int = 0) -> np.random.Generator:
    """The generator of one link element (see the module docstring)."""
    return seeds.stream(seed, "link", _FLOW_CODE[flow], _node_code(sender), _node_code(receiver), int(element))


def mavlink_impairment(links: Mapping[str, LinkImpairment], uav_id: int, direction: str) -> LinkImpairment | None:
    """The most specific MAVLink impairment of UAV ``uav_id`` in ``direction`` (None: perfect)."""
    if direction not in MAVLINK_DIRECTIONS:
        raise ValueError(f"direction must be one of {MAVLINK_DIRECTIONS}, got {direction!r}")
    u = int(uav_id)
    for n in (f"mavlink.uav{u}.{direction}", f"mavlink.uav{u}", f"mavlink.{direction}", "mavlink"):
        if n in links:
            imp = links[n]
            return None if imp.is_perfect else imp
    return None


def zenoh_chain(links: Mapping[str, LinkImpairment], flow: str, sender: str, receiver: str
                ) -> list[tuple[str, LinkImpairment]]:
    """``[(name, impairment), ...]`` in series for one Zenoh link (empty: perfect)."""
    if flow not in ZENOH_FLOWS:
        raise ValueError(f"flow must be one of {ZENOH_FLOWS}, got {flow!r}")
    out = []
    for n in (f"zenoh.{flow}", "zenoh.all"):
        if n in links:
            out.append((n, links[n]))
            break
    for nd in (sender, receiver):
        n = f"node.{nd}"
        if n in links:
            out.append((n, links[n]))
    return [(n, i) for n, i in out if not i.is_perfect]


class ChainChannel:
    """Several :class:`LinkChannel` in series (what leaves one enters the next at its arrival
    time); same ``submit`` / ``poll`` / ``drain_events`` / ``next_due_s`` as one channel."""

    def __init__(self, channels: list[LinkChannel]) -> None:
        if not channels:
            raise ValueError("a chain needs at least one channel")
        self.channels = list(channels)
        self._t = [-math.inf] * len(channels)

    def submit(self, time_s: float, payload: bytes) -> int:
        self._t[0] = max(self._t[0], float(time_s))
        return self.channels[0].submit(self._t[0], payload)

    def poll(self, now_s: float) -> list[Delivery]:
        out = self.channels[0].poll(now_s)
        for i, ch in enumerate(self.channels[1:], start=1):
            for d in out:
                self._t[i] = max(self._t[i], d.deliver_time_s)
                ch.submit(self._t[i], d.payload)
            out = ch.poll(now_s)
        return out

    def next_due_s(self) -> float | None:
        ts = [t for t in (ch.next_due_s() for ch in self.channels) if t is not None]
        return min(ts) if ts else None

    def drain_events(self) -> list[FaultEvent]:
        ev = []
        for ch in self.channels:
            ev.extend(ch.drain_events())
        return ev


def make_channel(chain: list[tuple[str, LinkImpairment]], seed: int, flow: str, sender: str, receiver: str,
                 label: str) -> ChainChannel | None:
    """The :class:`ChainChannel` of one link (None if the chain is empty). Events are named
    ``"<table name> <label>"`` (e.g. ``"zenoh.states uav2->muav"``)."""
    if not chain:
        return None
    return ChainChannel([LinkChannel(imp, link_rng(seed, flow, sender, receiver, e), f"{name} {label}")
                         for e, (name, imp) in enumerate(chain)])


def mavlink_channels(links: Mapping[str, LinkImpairment], seed: int, uav_id: int
                     ) -> tuple[ChainChannel | None, ChainChannel | None]:
    """(to_autopilot, to_companion) channels of UAV ``uav_id`` (None where perfect)."""
    out = []
    me = node_name(int(uav_id))
    for d in MAVLINK_DIRECTIONS:
        imp = mavlink_impairment(links, uav_id, d)
        snd, rcv = (me, me)
        out.append(make_channel([(f"mavlink.{d}", imp)] if imp is not None else [], seed, f"mavlink.{d}", snd, rcv,
                                f"uav{int(uav_id)}"))
    return out[0], out[1]


class ReceiveFaults:
    """The impaired view of one node's incoming Zenoh flows (subscriber side, mission time).

    ``links``: the scenario's impairments; ``me``: this node (``"muav"`` / ``"uav<ID>"``).
    :meth:`channel` builds (once) the chain of ``flow`` from ``sender``; None when perfect.
    """

    def __init__(self, links: Mapping[str, LinkImpairment], seed: int, me: str) -> None:
        self.links = dict(links)
        self.seed = int(seed)
        self.me = node_name(me)
        self._ch: dict[tuple[str, str], ChainChannel | None] = {}
        self.events: list[FaultEvent] = []

    @property
    def active(self) -> bool:
        return any(n.startswith(("zenoh.", "node.")) and not i.is_perfect for n, i in self.links.items())

    def channel(self, flow: str, sender: str) -> ChainChannel | None:
        key = (flow, sender)
        if key not in self._ch:
            chain = zenoh_chain(self.links, flow, sender, self.me)
            self._ch[key] = make_channel(chain, self.seed, f"zenoh.{flow}", sender, self.me, f"{sender}->{self.me}")
        return self._ch[key]

    def collect_events(self) -> list[FaultEvent]:
        """Move the channels' new events into :attr:`events` and return the new ones."""
        new = []
        for ch in self._ch.values():
            if ch is not None:
                new.extend(ch.drain_events())
        self.events.extend(new)
        return new
