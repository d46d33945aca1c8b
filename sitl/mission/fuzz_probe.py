"""Liveness of a fuzzed lockstep mission (issue 13 must-show; used by :mod:`sitl.mission.fuzz`).

The mesh processes answer no questions of their own, so the probe of the Zenoh and companion-link
targets is the lockstep barrier itself: the launcher's ``TICK(k)`` is a valid request that every
companion, the world and the MUAV must answer with ``DONE(k)``. :class:`CycleProbe` is an
independent Zenoh session (its own process thread, not the launcher's) that timestamps each TICK
and each DONE it sees and reports, per cycle, the round trip ``t(last DONE(k)) - t(TICK(k))`` and
the gap between consecutive TICKs. A process stalled by the fuzz shows as a long round trip; a
lost answer is re-requested by the lockstep's own bounded resends (companion.mesh.lockstep).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.mesh.session import open_session

#: a cycle whose TICK -> last DONE round trip exceeds this is a stall (s).
STALL_S: float = 0.100


def round_trip_summary(rtt_s, gaps_s, stall_s: float = STALL_S) -> dict:
    """Median / p99 / max of the round trips and tick gaps (ms) and the round trips over ``stall_s`` (pure)."""
    r, g = np.asarray(list(rtt_s), float), np.asarray(list(gaps_s), float)
    q = lambda a, p: float(np.quantile(a, p)) * 1e3 if a.size else float("nan")    # noqa: E731
    return {"cycles": int(r.size), "rtt_median_ms": q(r, 0.5), "rtt_p99_ms": q(r, 0.99), "rtt_max_ms": q(r, 1.0),
            "tick_gap_max_ms": q(g, 1.0), "stalls": int((r > stall_s).sum())}


class CycleProbe(threading.Thread):
    """Watches ``keys.tick`` and ``keys.all_done`` of a mission on ``endpoint`` until :meth:`stop`;
    ``expect`` = the number of DONEs per cycle (companions + world + MUAV)."""

    def __init__(self, endpoint: str, keys: Keys, expect: int) -> None:
        super().__init__(daemon=True)
        self.endpoint, self.keys, self.expect = endpoint, keys, int(expect)
        self.tick_t: dict[int, float] = {}
        self.done_t: dict[int, list[float]] = {}
        self.error: BaseException | None = None
        self._stop_ev = threading.Event()
        self._lock = threading.Lock()

    def _on(self, sample) -> None:
        now = time.monotonic()
        try:
            msg = codec.decode_for_key(self.keys, str(sample.key_expr), sample.payload.to_bytes())
        except ValueError:
            return                                  # fuzz: not ours to count
        with self._lock:
            if isinstance(msg, codec.TickMsg):
                self.tick_t.setdefault(msg.cycle, now)
            elif isinstance(msg, codec.DoneMsg):
                self.done_t.setdefault(msg.cycle, []).append(now)

    def run(self) -> None:
        sess = None
        try:
            end = time.monotonic() + 120.0
            while sess is None:
                try:
                    sess = open_session("client", connect=[self.endpoint])
                except Exception:
                    if time.monotonic() > end or self._stop_ev.is_set():
                        raise
                    time.sleep(0.1)
            subs = [sess.declare_subscriber(self.keys.tick, self._on),
                    sess.declare_subscriber(self.keys.all_done, self._on)]
            self._stop_ev.wait()
            for s in subs:
                s.undeclare()
        except BaseException as exc:
            self.error = exc
        finally:
            if sess is not None:
                sess.close()

    def stop(self) -> None:
        self._stop_ev.set()
        self.join(30.0)

    def summary(self) -> dict:
        with self._lock:
            ticks = dict(self.tick_t)
            dones = {k: list(v) for k, v in self.done_t.items()}
        rtt = [max(dones[k]) - t for k, t in ticks.items() if len(dones.get(k, ())) >= self.expect]
        ks = sorted(ticks)
        gaps = [ticks[b] - ticks[a] for a, b in zip(ks, ks[1:]) if b == a + 1]
        out = round_trip_summary(rtt, gaps)
        out["incomplete_cycles"] = sum(1 for k in ticks if len(dones.get(k, ())) < self.expect)
        return out
