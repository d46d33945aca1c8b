"""Per-source token buckets for a UDP socket (issue 13 item 7: the SITL under bursts).

``SourceRateLimiter.admit(addr, now_s)``: a source starts with ``burst`` tokens, gains
``rate_per_s`` tokens per wall second (at most ``burst``) and spends one per datagram; a datagram
without a token is refused (the caller reads it and drops it undecoded, counted in ``dropped``).
At most ``max_sources`` sources are tracked, the least recently seen forgotten first.
"""

from __future__ import annotations


class SourceRateLimiter:
    def __init__(self, rate_per_s: float, burst: float, max_sources: int = 64) -> None:
        if not (rate_per_s > 0 and burst >= 1 and max_sources >= 1):
            raise ValueError(f"rate_per_s ({rate_per_s}) > 0, burst ({burst}) >= 1, max_sources ({max_sources}) >= 1")
        self.rate_per_s = float(rate_per_s)
        self.burst = float(burst)
        self.max_sources = int(max_sources)
        #: source -> [tokens, last wall time s]
        self._buckets: dict[object, list[float]] = {}
        self.dropped = 0

    def admit(self, addr, now_s: float) -> bool:
        """True if one datagram from ``addr`` at wall time ``now_s`` (s) may pass."""
        b = self._buckets.get(addr)
        if b is None:
            if len(self._buckets) >= self.max_sources:
                del self._buckets[min(self._buckets, key=lambda a: self._buckets[a][1])]
            b = self._buckets[addr] = [self.burst, now_s]
        b[0] = min(self.burst, b[0] + max(0.0, now_s - b[1]) * self.rate_per_s)
        b[1] = now_s
        if b[0] < 1.0:
            self.dropped += 1
            return False
        b[0] -= 1.0
        return True
