"""Typed mission event records (issue 11 item 6): what the world's referee, the MUAV and the
launcher report, as frozen dataclasses instead of raw dicts.

Each record's :meth:`Event.as_dict` is the JSON form of the run folder's records
(``world.json`` / ``muav.json`` ``events``, ``summary.json``): ``{"kind": ..., "time_s": ..., <fields>}``,
the same keys as before the records were typed, so old run folders still load. Times are
mission time, s; positions ENU, m.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar


@dataclass(frozen=True)
class Event:
    """Base: mission time ``time_s`` (s) of the cycle in which it happened."""

    kind: ClassVar[str] = "event"
    time_s: float

    def as_dict(self) -> dict:
        """``{"kind": kind, "time_s": ..., <fields in declaration order>}`` (JSON-ready; tuples -> lists)."""
        d: dict = {"kind": self.kind}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d


# ------------------------------------------------------------------ referee (sitl.world)
@dataclass(frozen=True)
class Collision(Event):
    """UAV ``uav_id`` came within obstacle radius + half span of ``obstacle`` (closest approach ``distance_m``)."""

    kind: ClassVar[str] = "collision"
    obstacle: str
    uav_id: int
    distance_m: float


@dataclass(frozen=True)
class GroundImpact(Event):
    """UAV ``uav_id`` fell below the ground-impact altitude (``altitude_m`` above the flat terrain):
    terminal for that UAV in the referee."""

    kind: ClassVar[str] = "ground-impact"
    uav_id: int
    altitude_m: float


# ------------------------------------------------------------------ MUAV (companion.muav)
@dataclass(frozen=True)
class ReportsLost(Event):
    """The MUAV has not heard UAV ``uav_id`` since ``last_s``."""

    kind: ClassVar[str] = "reports-lost"
    uav_id: int
    last_s: float


@dataclass(frozen=True)
class ReportsRestored(Event):
    """UAV ``uav_id`` is heard again after ``silent_s`` s."""

    kind: ClassVar[str] = "reports-restored"
    uav_id: int
    silent_s: float


@dataclass(frozen=True)
class UavDropped(Event):
    """UAV ``uav_id`` silent for ``silent_s`` s: no longer propagated in the formation."""

    kind: ClassVar[str] = "uav-dropped"
    uav_id: int
    silent_s: float


@dataclass(frozen=True)
class Reallocate(Event):
    """The VFTs are reallocated over ``uav_ids`` (``lost`` / ``joined`` since the last cycle)."""

    kind: ClassVar[str] = "reallocate"
    uav_ids: tuple[int, ...]
    lost: tuple[int, ...]
    joined: tuple[int, ...]


@dataclass(frozen=True)
class VfeoError(Event):
    """The VFEO solver failed (``error``); the nominal VFTs are flown."""

    kind: ClassVar[str] = "vfeo-error"
    error: str


@dataclass(frozen=True)
class Vfeo(Event):
    """VFEO ran for ``obstacle``: predicted eps_P(k+1) of the uniform formation and of the optimum, m."""

    kind: ClassVar[str] = "vfeo"
    obstacle: str
    predicted_eps_p_m: float
    vfeo_eps_p_m: float


@dataclass(frozen=True)
class VfeoRejected(Vfeo):
    """VFEO's optimum was not better than the uniform VFTs: not flown (``vfeo.reject_worse``)."""

    kind: ClassVar[str] = "vfeo-rejected"
