"""Byte counters of the mesh (issue 17: the ISAC communication overhead from the mesh's own counts).

:class:`TrafficCounter` counts, per inbox kind (``state``, ``report``, ``vfts0`` ..., the names of
:func:`companion.mesh.codec.inbox_kind`), the payloads and payload bytes a node published and the
valid ones it received. Payload bytes are the codec's encoded message (header included), not
zenoh's framing. ``MeshNode.traffic`` holds one; the process record's ``mesh.traffic`` is its
:meth:`TrafficCounter.as_dict`.
"""

from __future__ import annotations

import threading
from collections import defaultdict


class TrafficCounter:
    """Thread-safe ``{direction: {kind: [messages, bytes]}}`` counters."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._c: dict[str, dict[str, list[int]]] = {"sent": defaultdict(lambda: [0, 0]),
                                                     "received": defaultdict(lambda: [0, 0])}

    def add(self, direction: str, kind: str, n_bytes: int) -> None:
        """Count one payload of ``n_bytes`` in ``direction`` (``sent`` / ``received``)."""
        with self._lock:
            c = self._c[direction][str(kind)]
            c[0] += 1
            c[1] += int(n_bytes)

    def as_dict(self) -> dict:
        """``{"sent": {kind: {"messages": n, "bytes": b}}, "received": {...}}``."""
        with self._lock:
            return {d: {k: {"messages": v[0], "bytes": v[1]} for k, v in sorted(c.items())}
                    for d, c in self._c.items()}
