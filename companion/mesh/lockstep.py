"""Bounded lockstep waits: budgets, who finishes what, and the counted, logged absences.

Pure (logging + :mod:`companion.mesh.inbox` types; no zenoh). Issue 11 item 3 / issue 13 item 5:
every lockstep wait is bounded and, when it gives up, names the missing senders and the key;
it then returns what it has and the cycle goes on down the same path as a lost message.

Budgets (wall s, lockstep only; realtime waits are bounded by a fraction of ``dt_s`` already):

* a process's waits of one cycle share :data:`CYCLE_BUDGET_S`, counted from the TICK of that
  cycle, so a cycle with six waits cannot take six timeouts;
* the launcher waits :data:`LAUNCHER_DONE_WAIT_S` for the DONEs of a cycle, longer than the
  budget plus the time to finish the cycle, so a process whose waits timed out still reports
  DONE before the launcher gives up on it.

``FINISHED_BY``: the DONE of the sender of these inbox kinds (the world's echo, the MUAV's VFTS
and OBSTACLES) lists the kinds it published in that cycle (``DoneMsg.sent_kinds``), so a
receiver that has the DONE knows which of them will not come (the MUAV skips a cycle in which
no STATE reached it: issue 13 row 7): absent, not waited for. The MUAV's REPORTS wait cannot
use the companions' DONE (it comes after the companions' own wait for the MUAV's VFTS).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field

from companion.mesh.inbox import WaitOutcome
from companion.mesh.keys import Keys

#: One process's waits within one lockstep cycle, together (wall s from its TICK).
CYCLE_BUDGET_S: float = 15.0
#: The launcher's wait for every DONE of a cycle (wall s from its TICK); > CYCLE_BUDGET_S.
LAUNCHER_DONE_WAIT_S: float = 20.0
#: Inbox kind -> inbox kind of the DONE that ends the sender's publications of a cycle.
FINISHED_BY: dict[str, str] = {"vfts0": "done:muav", "vfts1": "done:muav", "vfts2": "done:muav",
                               "obstacle": "done:muav", "echo": "done:world"}
#: Seconds between two log lines of the same (kind, what) (later ones are counted, not logged).
LOG_EVERY_S: float = 5.0

log = logging.getLogger("skyweave.mesh.lockstep")


def key_of(keys: Keys, kind: str, sender: int) -> str:
    """The key expression a (inbox kind, sender) message travels on (for messages naming it)."""
    if kind == "state":
        return keys.state(sender)
    if kind == "report":
        return keys.report(sender)
    if kind == "detections":
        return keys.detections(sender)
    if kind == "echo":
        return keys.echo(sender)
    if kind.startswith("vfts"):
        return keys.vfts
    if kind == "obstacle":
        return keys.obstacle
    if kind == "tick":
        return keys.tick
    if kind.startswith("done:"):
        role = kind.split(":", 1)[1]
        return {"world": keys.world_done, "muav": keys.muav_done}.get(role) or keys.uav_done(sender)
    return f"{keys.base}/uav/{sender}/{kind}"


def missing_dones(keys: Keys, missing) -> str:
    """``[companion 1 (skyweave/m/uav/1/done), world 1 (skyweave/m/world/done)]`` for the
    launcher's failure message: each (role, id) whose DONE did not come, with its key."""
    out = []
    for role, ident in missing:
        key = {"world": keys.world_done, "muav": keys.muav_done}.get(role) or keys.uav_done(ident)
        out.append(f"{role} {ident} ({key})")
    return "[" + ", ".join(out) + "]"


def describe(keys: Keys, o: WaitOutcome) -> str:
    """One line naming what a wait lacked: ``state cycle 12: missing [3 (skyweave/m/uav/3/state)]``."""
    parts = []
    for label, ids in (("missing", o.missing), ("rejected", o.rejected), ("skipped", o.skipped)):
        if ids:
            parts.append(f"{label} [" + ", ".join(f"{s} ({key_of(keys, o.kind, s)})" for s in sorted(ids)) + "]")
    return f"{o.kind} cycle {o.cycle}: " + "; ".join(parts) + f" after {o.waited_s:.2f} s"


class RateLimitedLog:
    """``warn(what, text)``: at most one line per ``what`` every ``every_s`` wall s; the lines in
    between are counted and their number is added to the next line."""

    def __init__(self, logger: logging.Logger = log, every_s: float = LOG_EVERY_S) -> None:
        self.logger, self.every_s = logger, float(every_s)
        self._last: dict[str, float] = {}
        self._held: Counter = Counter()

    def warn(self, what: str, text: str) -> bool:
        now = time.monotonic()
        if now - self._last.get(what, -1e18) < self.every_s:
            self._held[what] += 1
            return False
        held = self._held.pop(what, 0)
        self._last[what] = now
        self.logger.warning("%s%s", text, f" (+{held} similar not logged)" if held else "")
        return True


@dataclass
class WaitStats:
    """Counters of the lockstep waits of one process (they reach its record and the summary)."""

    waits: int = 0
    timed_out: int = 0                                          #: waits that gave up (missing senders)
    absent_missing: Counter = field(default_factory=Counter)    #: "kind:sender" -> cycles given up on
    absent_rejected: Counter = field(default_factory=Counter)   #: "kind:sender" -> rejected payloads
    absent_skipped: Counter = field(default_factory=Counter)    #: "kind:sender" -> sender finished without it
    rejected_payloads: int = 0                                  #: bodies rejected with a readable header
    last_timeout: str = ""                                      #: describe() of the last timed-out wait

    def note(self, o: WaitOutcome, keys: Keys, logger: RateLimitedLog | None = None) -> None:
        self.waits += 1
        for counter, ids in ((self.absent_missing, o.missing), (self.absent_rejected, o.rejected),
                             (self.absent_skipped, o.skipped)):
            for s in ids:
                counter[f"{o.kind}:{s}"] += 1
        if o.timed_out:
            self.timed_out += 1
            self.last_timeout = describe(keys, o)
            if logger is not None:
                logger.warn(f"timeout {o.kind}", f"lockstep wait timed out: {self.last_timeout}")
        elif o.rejected and logger is not None:
            logger.warn(f"rejected {o.kind}", f"absent (payload rejected): {describe(keys, o)}")

    def as_dict(self) -> dict:
        return {"waits": self.waits, "timed_out": self.timed_out, "absent_missing": dict(self.absent_missing),
                "absent_rejected": dict(self.absent_rejected), "absent_skipped": dict(self.absent_skipped),
                "rejected_payloads": self.rejected_payloads, "last_timeout": self.last_timeout}


def budget_left_s(cycle_end_monotonic: float | None, requested_s: float | None, default_s: float) -> float:
    """The timeout of one wait: ``requested_s`` if given (realtime and explicit waits), else what
    is left of the cycle's budget (``cycle_end_monotonic``; ``default_s`` before the first TICK)."""
    if requested_s is not None:
        return max(float(requested_s), 0.0)
    if cycle_end_monotonic is None:
        return float(default_s)
    return max(cycle_end_monotonic - time.monotonic(), 0.0)


def absence_summary(mesh: dict) -> dict:
    """The summary's view of one part's ``mesh`` counters (MeshProcess.mesh_counters): waits that
    timed out, absences by cause, and the inbox's bound drops (0 everywhere in a clean run)."""
    ls, ib = mesh.get("lockstep", {}), mesh.get("inbox", {})
    return {"timed_out_waits": int(ls.get("timed_out", 0)),
            "absent_missing": int(sum(ls.get("absent_missing", {}).values())),
            "absent_rejected": int(sum(ls.get("absent_rejected", {}).values())),
            "absent_skipped": int(sum(ls.get("absent_skipped", {}).values())),
            "inbox_dropped": int(ib.get("future_dropped", 0)) + int(ib.get("crowd_dropped", 0)),
            "late": int(ib.get("late", 0))}
