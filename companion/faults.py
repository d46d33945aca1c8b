"""Link impairments (issue 8, item 1): a pure, deterministic fault-injection core.

Nothing here imports pymavlink or zenoh: a link shell (MAVLink companion <->
autopilot, a Zenoh flow) hands every outgoing payload to a :class:`LinkChannel`
with ``submit(time_s, payload)`` and forwards what ``poll(now_s)`` releases.
Every injected fault is a typed :class:`FaultEvent` so the mission record can
store it.

Model of one link, per submitted packet (sequence number ``seq`` = 0, 1, ... in
submission order), in this order:

1. **blackout** - submitted inside a blackout/partition window -> dropped.
2. **loss** - independent (Bernoulli) loss with ``loss_prob``.
3. **burst_loss** - Gilbert-Elliott two-state Markov loss: the state of packet
   n is drawn from the stationary distribution for n = 0, then follows the
   chain ``good -> bad`` with ``p_good_to_bad`` and ``bad -> good`` with
   ``p_bad_to_good`` once per packet; the packet is lost with ``loss_in_good``
   or ``loss_in_bad``. The chain advances on every packet (including those
   dropped by stages 1-2), so its statistics are per submitted packet.
4. **corrupt** - with ``corrupt_prob``, ``corrupt_bytes`` distinct bytes are
   XORed with a non-zero value (the payload changes, its length does not).
   Empty payloads cannot be corrupted (nothing logged).
5. **queue_overflow** - bandwidth cap: the sender serialises packets at
   ``bandwidth_bytes_per_s`` (a packet of L bytes occupies L / bandwidth s);
   a packet that would make the backlog (bytes not yet sent) exceed
   ``queue_limit_bytes`` is dropped. The cap applies to what leaves the sender;
   jitter afterwards may bunch arrivals.
6. **delay and jitter** - arrival = end of transmission + ``delay_s`` +
   U(0, ``jitter_s``) (never earlier than ``delay_s``; jitter alone can reorder
   packets sent closer together than ``jitter_s``). Not logged per packet: the
   config is the record, the delivery carries both times.
7. **blackout** - arriving inside a window -> dropped (the link is down at
   both ends). A packet sent before and arriving after a window is delivered.
8. **duplicate** - with ``duplicate_prob`` a copy is delivered too, with its own
   jitter draw (after the original on a tie).
9. **reorder** - with ``reorder_prob`` the packet is held until
   ``reorder_depth`` later packets of the link have been scheduled, and is
   delivered right after the last of them (so exactly ``reorder_depth``
   packets overtake it), or at ``reorder_timeout_s`` after its own arrival
   time if the link goes quiet first.

Determinism: each mechanism draws from its own sub-stream spawned from the one
``numpy.random.Generator`` given to the channel, and draws once per submitted
packet whether or not an earlier stage dropped it. Same seed + same
submissions -> identical deliveries and events; enabling one mechanism does not
change the pattern of another.
"""

from __future__ import annotations

import enum
import heapq
import math
from dataclasses import dataclass, field, fields
from typing import Any, Iterable, Mapping

import numpy as np

__all__ = [
    "GilbertElliott",
    "LinkImpairment",
    "FaultKind",
    "FaultEvent",
    "Delivery",
    "LinkChannel",
    "gilbert_elliott_loss_rate",
    "gilbert_elliott_loss_rate_variance",
    "parse_link_impairments",
    "simulate_link",
]


# --------------------------------------------------------------------------- validation


def _num(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{where} must be a number, got {v!r}")
    x = float(v)
    if math.isnan(x):
        raise ValueError(f"{where} must not be NaN")
    return x


def _prob(where: str, v: Any) -> float:
    x = _num(where, v)
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"{where} must be a probability in [0, 1], got {x!r}")
    return x


def _time(where: str, v: Any) -> float:
    x = _num(where, v)
    if not math.isfinite(x) or x < 0.0:
        raise ValueError(f"{where} must be a finite non-negative time in s, got {x!r}")
    return x


def _posint(where: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{where} must be an integer, got {v!r}")
    if int(v) < 1:
        raise ValueError(f"{where} must be >= 1, got {v!r}")
    return int(v)


def _check_keys(where: str, d: Any, allowed: Iterable[str]) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise ValueError(f"{where} must be a table, got {type(d).__name__}")
    allowed = set(allowed)
    unknown = set(d) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    return d


# --------------------------------------------------------------------------- analytic


def gilbert_elliott_loss_rate(
    p_good_to_bad: float, p_bad_to_good: float, loss_in_good: float, loss_in_bad: float
) -> float:
    """Stationary loss rate of a Gilbert-Elliott channel (dimensionless, per packet).

    pi_bad = p_gb / (p_gb + p_bg), pi_good = 1 - pi_bad,
    L = pi_good * loss_in_good + pi_bad * loss_in_bad.
    Raises ValueError for invalid probabilities or p_gb + p_bg = 0 (no unique
    stationary distribution).
    """
    p_gb = _prob("p_good_to_bad", p_good_to_bad)
    p_bg = _prob("p_bad_to_good", p_bad_to_good)
    l_g = _prob("loss_in_good", loss_in_good)
    l_b = _prob("loss_in_bad", loss_in_bad)
    if p_gb + p_bg <= 0.0:
        raise ValueError("p_good_to_bad + p_bad_to_good must be > 0 (stationary distribution undefined)")
    pi_bad = p_gb / (p_gb + p_bg)
    return (1.0 - pi_bad) * l_g + pi_bad * l_b


def gilbert_elliott_loss_rate_variance(
    p_good_to_bad: float, p_bad_to_good: float, loss_in_good: float, loss_in_bad: float, n_packets: int
) -> float:
    """Asymptotic variance of the measured loss rate over ``n_packets`` (stationary start).

    With X_n the loss indicator, lambda = 1 - p_gb - p_bg the chain's second
    eigenvalue and Cov(X_0, X_k) = (l_b - l_g)^2 pi_g pi_b lambda^k (k >= 1):
    Var(mean) ~= [L (1 - L) + 2 (l_b - l_g)^2 pi_g pi_b lambda / (1 - lambda)] / N.
    """
    loss = gilbert_elliott_loss_rate(p_good_to_bad, p_bad_to_good, loss_in_good, loss_in_bad)
    n = _posint("n_packets", n_packets)
    s = float(p_good_to_bad) + float(p_bad_to_good)
    pi_bad = float(p_good_to_bad) / s
    lam = 1.0 - s
    corr = 2.0 * (float(loss_in_bad) - float(loss_in_good)) ** 2 * pi_bad * (1.0 - pi_bad) * lam / (1.0 - lam)
    return (loss * (1.0 - loss) + corr) / n


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class GilbertElliott:
    """Gilbert-Elliott bursty loss: per-packet transition and per-state loss probabilities."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_good: float = 0.0
    loss_in_bad: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _prob(f"gilbert_elliott.{f.name}", getattr(self, f.name)))
        if self.p_good_to_bad + self.p_bad_to_good <= 0.0:
            raise ValueError(
                "gilbert_elliott.p_good_to_bad + gilbert_elliott.p_bad_to_good must be > 0"
            )

    @property
    def loss_rate(self) -> float:
        """Stationary loss rate (see :func:`gilbert_elliott_loss_rate`)."""
        return gilbert_elliott_loss_rate(self.p_good_to_bad, self.p_bad_to_good, self.loss_in_good, self.loss_in_bad)

    @property
    def pi_bad(self) -> float:
        """Stationary probability of the bad state."""
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "gilbert_elliott") -> "GilbertElliott":
        d = _check_keys(where, d, (f.name for f in fields(cls)))
        for k in ("p_good_to_bad", "p_bad_to_good"):
            if k not in d:
                raise ValueError(f"{where}: missing required key {k!r}")
        return cls(**dict(d))


@dataclass(frozen=True)
class LinkImpairment:
    """Impairments of one link (all default to a perfect link). Units in names.

    ``blackout_windows_s`` are half-open ``[start_s, end_s)`` intervals of
    link time (s), sorted and non-overlapping; a partition of a node is a
    blackout on each of its links. ``bandwidth_bytes_per_s = None`` is no cap;
    ``queue_limit_bytes = None`` with a cap is an unbounded queue.
    """

    loss_prob: float = 0.0
    gilbert_elliott: GilbertElliott | None = None
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate_prob: float = 0.0
    reorder_prob: float = 0.0
    reorder_depth: int = 1
    reorder_timeout_s: float = 1.0
    corrupt_prob: float = 0.0
    corrupt_bytes: int = 1
    bandwidth_bytes_per_s: float | None = None
    queue_limit_bytes: int | None = None
    blackout_windows_s: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        s = object.__setattr__
        for name in ("loss_prob", "duplicate_prob", "reorder_prob", "corrupt_prob"):
            s(self, name, _prob(name, getattr(self, name)))
        for name in ("delay_s", "jitter_s", "reorder_timeout_s"):
            s(self, name, _time(name, getattr(self, name)))
        for name in ("reorder_depth", "corrupt_bytes"):
            s(self, name, _posint(name, getattr(self, name)))
        ge = self.gilbert_elliott
        if ge is not None and not isinstance(ge, GilbertElliott):
            if isinstance(ge, Mapping):
                s(self, "gilbert_elliott", GilbertElliott.from_dict(ge))
            else:
                raise ValueError(f"gilbert_elliott must be a GilbertElliott or a table, got {ge!r}")
        bw = self.bandwidth_bytes_per_s
        if bw is not None:
            bw = _num("bandwidth_bytes_per_s", bw)
            if not math.isfinite(bw) or bw <= 0.0:
                raise ValueError(f"bandwidth_bytes_per_s must be finite and > 0 (or omitted), got {bw!r}")
            s(self, "bandwidth_bytes_per_s", bw)
        if self.queue_limit_bytes is not None:
            if bw is None:
                raise ValueError("queue_limit_bytes needs bandwidth_bytes_per_s (the queue drains at the cap)")
            s(self, "queue_limit_bytes", _posint("queue_limit_bytes", self.queue_limit_bytes))
        s(self, "blackout_windows_s", self._windows(self.blackout_windows_s))

    @staticmethod
    def _windows(raw: Any) -> tuple[tuple[float, float], ...]:
        if isinstance(raw, (str, bytes)) or not isinstance(raw, Iterable):
            raise ValueError(f"blackout_windows_s must be a list of [start_s, end_s], got {raw!r}")
        out: list[tuple[float, float]] = []
        for i, w in enumerate(raw):
            where = f"blackout_windows_s[{i}]"
            if isinstance(w, (str, bytes)) or not isinstance(w, Iterable):
                raise ValueError(f"{where} must be [start_s, end_s], got {w!r}")
            w = tuple(w)
            if len(w) != 2:
                raise ValueError(f"{where} must be [start_s, end_s], got {w!r}")
            a, b = _time(f"{where}.start_s", w[0]), _time(f"{where}.end_s", w[1])
            if not a < b:
                raise ValueError(f"{where}: start_s must be < end_s, got [{a}, {b}]")
            if out and a < out[-1][1]:
                raise ValueError(f"{where}: windows must be sorted and non-overlapping (starts at {a} < previous end {out[-1][1]})")
            out.append((a, b))
        return tuple(out)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "link") -> "LinkImpairment":
        """From a TOML table (``[links.mavlink]``); unknown keys raise ValueError.

        ``gilbert_elliott`` is a sub-table, ``blackout_windows_s`` a list of
        ``[start_s, end_s]`` pairs. Error messages are prefixed with ``where``.
        """
        d = _check_keys(where, d, (f.name for f in fields(cls)))
        kw = dict(d)
        if "gilbert_elliott" in kw:
            kw["gilbert_elliott"] = GilbertElliott.from_dict(kw["gilbert_elliott"], f"{where}.gilbert_elliott")
        try:
            return cls(**kw)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    @property
    def is_perfect(self) -> bool:
        """True when the link injects nothing (a LinkChannel then only passes packets through)."""
        return self == LinkImpairment()

    def in_blackout(self, time_s: float) -> bool:
        """Whether ``time_s`` lies in a blackout window ``[start_s, end_s)``."""
        return any(a <= time_s < b for a, b in self.blackout_windows_s)


_FIELD_NAMES = frozenset(f.name for f in fields(LinkImpairment))


def parse_link_impairments(links: Mapping[str, Any], where: str = "links") -> dict[str, LinkImpairment]:
    """Parse a scenario's ``[links]`` table into ``{"mavlink": ..., "zenoh.reports": ...}``.

    A table with any impairment key is one link; a table without is a namespace
    whose values must all be tables (``[links.zenoh.reports]`` -> ``"zenoh.reports"``).
    """
    if not isinstance(links, Mapping):
        raise ValueError(f"{where} must be a table, got {type(links).__name__}")
    out: dict[str, LinkImpairment] = {}

    def walk(prefix: str, d: Mapping[str, Any]) -> None:
        for k, v in d.items():
            name = f"{prefix}.{k}" if prefix else str(k)
            if not isinstance(v, Mapping):
                raise ValueError(f"{where}.{name} must be a table (a link or a group of links), got {v!r}")
            if not v or _FIELD_NAMES & set(v):
                out[name] = LinkImpairment.from_dict(v, f"{where}.{name}")
            else:
                walk(name, v)

    walk("", links)
    return out


# --------------------------------------------------------------------------- records


class FaultKind(str, enum.Enum):
    """Kinds of injected fault."""

    BLACKOUT = "blackout"
    LOSS = "loss"
    BURST_LOSS = "burst_loss"
    CORRUPT = "corrupt"
    QUEUE_OVERFLOW = "queue_overflow"
    DUPLICATE = "duplicate"
    REORDER = "reorder"


#: Kinds that drop the packet.
DROP_KINDS = frozenset({FaultKind.BLACKOUT, FaultKind.LOSS, FaultKind.BURST_LOSS, FaultKind.QUEUE_OVERFLOW})


@dataclass(frozen=True)
class FaultEvent:
    """One injected fault: link time (s) it was injected at, link name, kind, packet seq, detail."""

    time_s: float
    link: str
    kind: FaultKind
    seq: int
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form for the mission record (``kind`` as its string value)."""
        return {"time_s": self.time_s, "link": self.link, "kind": self.kind.value, "seq": self.seq,
                "detail": self.detail}


@dataclass(frozen=True)
class Delivery:
    """One packet leaving the link: arrival time (s), payload, seq, submission time (s), copy flag."""

    deliver_time_s: float
    payload: bytes
    seq: int
    sent_time_s: float
    duplicate: bool = False


# --------------------------------------------------------------------------- channel

_STREAMS = ("loss", "ge", "corrupt", "jitter", "duplicate", "reorder", "corrupt_bytes")
#: Uniforms drawn per stream per submitted packet.
_DRAWS = {"loss": 1, "ge": 2, "corrupt": 1, "jitter": 1, "duplicate": 2, "reorder": 1}
_BLOCK_PACKETS = 1024


class _Uniforms:
    """Per-packet uniforms of one stream, drawn in blocks (same values as one-by-one draws)."""

    def __init__(self, gen: np.random.Generator, per_packet: int) -> None:
        self._gen, self._k = gen, per_packet
        self._buf: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._buf):
            self._buf = self._gen.random((_BLOCK_PACKETS, self._k)).tolist()
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


@dataclass
class _Held:
    delivery: Delivery
    remaining: int
    timeout_s: float


class LinkChannel:
    """One impaired link: ``submit(time_s, payload)``, then ``poll(now_s)`` for the due deliveries.

    ``rng`` is the run's one seed source; the channel spawns its own sub-streams
    from it at construction. Times (submit and poll) must be non-decreasing.
    ``events`` holds every :class:`FaultEvent` in injection order;
    ``drain_events()`` returns and clears the new ones.
    """

    def __init__(self, impairment: LinkImpairment, rng: np.random.Generator, link: str = "link") -> None:
        if not isinstance(impairment, LinkImpairment):
            raise ValueError(f"impairment must be a LinkImpairment, got {type(impairment).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.impairment = impairment
        self.link = str(link)
        gens = dict(zip(_STREAMS, rng.spawn(len(_STREAMS))))
        self._u = {k: _Uniforms(gens[k], n) for k, n in _DRAWS.items()}
        self._corrupt_gen = gens["corrupt_bytes"]
        self.reset_state()

    def reset_state(self) -> None:
        """Forget queued packets, events and the GE state (the random streams continue)."""
        self.events: list[FaultEvent] = []
        self._events_read = 0
        self._heap: list[tuple[float, int, Delivery]] = []
        self._held: list[_Held] = []
        self._order = 0
        self._seq = 0
        self._now_s = -math.inf
        self._tx_free_s = -math.inf
        self._ge_bad: bool | None = None
        self.submitted = 0
        self.delivered = 0

    # ---- helpers
    def _log(self, time_s: float, kind: FaultKind, seq: int, detail: str = "") -> None:
        self.events.append(FaultEvent(float(time_s), self.link, kind, seq, detail))

    def _push(self, d: Delivery) -> None:
        heapq.heappush(self._heap, (d.deliver_time_s, self._order, d))
        self._order += 1

    def _advance(self, time_s: float, what: str) -> float:
        t = _num(what, time_s)
        if not math.isfinite(t):
            raise ValueError(f"{what} must be finite, got {t!r}")
        if t < self._now_s:
            raise ValueError(f"{what} must be non-decreasing: {t} < {self._now_s}")
        self._now_s = t
        # held (reordered) packets whose timeout has passed are released at their timeout
        keep = []
        for h in self._held:
            if h.timeout_s <= t:
                self._push(_replace_time(h.delivery, h.timeout_s))
            else:
                keep.append(h)
        self._held = keep
        return t

    def _schedule(self, d: Delivery) -> None:
        """Schedule a non-held delivery; it counts towards every held packet's depth."""
        self._push(d)
        keep = []
        for h in self._held:
            h.remaining -= 1
            if h.remaining <= 0:
                self._push(_replace_time(h.delivery, max(h.delivery.deliver_time_s, d.deliver_time_s)))
            else:
                keep.append(h)
        self._held = keep

    # ---- public
    def submit(self, time_s: float, payload: bytes) -> int:
        """Offer one packet at link time ``time_s`` (s); returns its seq. Faults are decided now."""
        imp = self.impairment
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise ValueError(f"payload must be bytes, got {type(payload).__name__}")
        t = self._advance(time_s, "time_s")
        data = bytes(payload)
        seq = self._seq
        self._seq += 1
        self.submitted += 1
        u = self._u
        # the same draws per stream per packet, whatever happens, so streams stay aligned
        (u_loss,) = u["loss"].next()
        u_ge_state, u_ge_loss = u["ge"].next()
        (u_corrupt,) = u["corrupt"].next()
        (u_jit,) = u["jitter"].next()
        u_dup, u_dup_jit = u["duplicate"].next()
        (u_reorder,) = u["reorder"].next()

        dropped = False
        if imp.in_blackout(t):
            self._log(t, FaultKind.BLACKOUT, seq, "sent inside a blackout window")
            dropped = True
        if not dropped and u_loss < imp.loss_prob:
            self._log(t, FaultKind.LOSS, seq, f"random loss p={imp.loss_prob:g}")
            dropped = True
        ge = imp.gilbert_elliott
        if ge is not None:
            if self._ge_bad is None:
                self._ge_bad = bool(u_ge_state < ge.pi_bad)
            else:
                p_switch = ge.p_bad_to_good if self._ge_bad else ge.p_good_to_bad
                if u_ge_state < p_switch:
                    self._ge_bad = not self._ge_bad
            p_loss = ge.loss_in_bad if self._ge_bad else ge.loss_in_good
            if not dropped and u_ge_loss < p_loss:
                self._log(t, FaultKind.BURST_LOSS, seq, "bad state" if self._ge_bad else "good state")
                dropped = True
        if not dropped and data and u_corrupt < imp.corrupt_prob:
            g = self._corrupt_gen  # its own stream: these draws never shift the others
            k = min(imp.corrupt_bytes, len(data))
            pos = np.sort(g.choice(len(data), size=k, replace=False))
            flips = g.integers(1, 256, size=k)
            buf = bytearray(data)
            for p_i, f_i in zip(pos, flips):
                buf[int(p_i)] ^= int(f_i)
            data = bytes(buf)
            self._log(t, FaultKind.CORRUPT, seq, "bytes " + ",".join(str(int(p)) for p in pos))
        if dropped:
            return seq
        # bandwidth cap: serialisation at the sender
        tx_end = t
        bw = imp.bandwidth_bytes_per_s
        if bw is not None:
            start = max(t, self._tx_free_s)
            backlog_bytes = (start - t) * bw
            if imp.queue_limit_bytes is not None and backlog_bytes + len(data) > imp.queue_limit_bytes + 1e-9:
                self._log(t, FaultKind.QUEUE_OVERFLOW, seq,
                          f"backlog {backlog_bytes:.0f} B + {len(data)} B > {imp.queue_limit_bytes} B")
                return seq
            tx_end = start + len(data) / bw
            self._tx_free_s = tx_end
        arrive = tx_end + imp.delay_s + imp.jitter_s * u_jit
        if imp.in_blackout(arrive):
            self._log(arrive, FaultKind.BLACKOUT, seq, "arrives inside a blackout window")
            return seq
        d = Delivery(arrive, data, seq, t)
        if u_reorder < imp.reorder_prob:
            self._log(t, FaultKind.REORDER, seq, f"held for {imp.reorder_depth} later packet(s)")
            self._held.append(_Held(d, imp.reorder_depth, arrive + imp.reorder_timeout_s))
        else:
            self._schedule(d)
        if u_dup < imp.duplicate_prob:
            arrive2 = tx_end + imp.delay_s + imp.jitter_s * u_dup_jit
            if imp.in_blackout(arrive2):
                self._log(arrive2, FaultKind.BLACKOUT, seq, "duplicate arrives inside a blackout window")
            else:
                self._log(t, FaultKind.DUPLICATE, seq, f"copy at {arrive2:.6f} s")
                self._push(Delivery(arrive2, data, seq, t, duplicate=True))
        return seq

    def poll(self, now_s: float) -> list[Delivery]:
        """Deliveries due by ``now_s`` (s), in order of delivery (time, then scheduling order)."""
        t = self._advance(now_s, "now_s")
        out = []
        while self._heap and self._heap[0][0] <= t:
            out.append(heapq.heappop(self._heap)[2])
        self.delivered += len(out)
        return out

    def flush(self) -> list[Delivery]:
        """Everything still in flight (held packets at their timeouts), in order of delivery."""
        for h in self._held:
            self._push(_replace_time(h.delivery, h.timeout_s))
        self._held = []
        out = [heapq.heappop(self._heap)[2] for _ in range(len(self._heap))]
        self.delivered += len(out)
        if out:
            self._now_s = max(self._now_s, out[-1].deliver_time_s)
        return out

    def next_due_s(self) -> float | None:
        """Earliest time (s) at which :meth:`poll` would release something (a scheduled arrival or
        a held packet's timeout); None when nothing is in flight."""
        ts = [h.timeout_s for h in self._held]
        if self._heap:
            ts.append(self._heap[0][0])
        return min(ts) if ts else None

    def drain_events(self) -> list[FaultEvent]:
        """The events logged since the last call (for the mission record)."""
        new = self.events[self._events_read:]
        self._events_read = len(self.events)
        return new

    @property
    def in_flight(self) -> int:
        """Packets scheduled or held but not yet delivered."""
        return len(self._heap) + len(self._held)


def _replace_time(d: Delivery, time_s: float) -> Delivery:
    return Delivery(time_s, d.payload, d.seq, d.sent_time_s, d.duplicate)


def simulate_link(
    impairment: LinkImpairment,
    submissions: Iterable[tuple[float, bytes]],
    rng: np.random.Generator,
    link: str = "link",
) -> tuple[list[Delivery], list[FaultEvent]]:
    """Run ``submissions`` ``[(time_s, payload), ...]`` (non-decreasing times) through one channel.

    Returns every delivery in order of delivery (polled at each submission
    time, then flushed) and every fault event.
    """
    ch = LinkChannel(impairment, rng, link)
    out: list[Delivery] = []
    for t, p in submissions:
        out.extend(ch.poll(t))
        ch.submit(t, p)
    out.extend(ch.flush())
    return out, list(ch.events)
