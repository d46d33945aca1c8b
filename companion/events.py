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


@dataclass(frozen=True)
class UavReleased(Event):
    """UAV ``uav_id``'s companion gave up authority (``authority``, e.g. ``"released"``): it leaves
    the formation (its VFT is reallocated over the others)."""

    kind: ClassVar[str] = "uav-released"
    uav_id: int
    authority: str


@dataclass(frozen=True)
class UavEngaged(Event):
    """UAV ``uav_id`` is back in the formation (``authority`` as carried in its STATE)."""

    kind: ClassVar[str] = "uav-engaged"
    uav_id: int
    authority: str


@dataclass(frozen=True)
class TrackUnpublishable(Event):
    """Track ``label`` failed the wire bounds (``error``): not published (a sender never publishes
    what receivers reject)."""

    kind: ClassVar[str] = "track-unpublishable"
    label: int
    error: str


# ------------------------------------------------------------------ companion (companion.companion_proc)
@dataclass(frozen=True)
class AutopilotLinkUnsigned(Event):
    """Start-up: the companion's MAVLink link ``link`` to its autopilot is not signed (issue 13 item 1)."""

    kind: ClassVar[str] = "autopilot-link-unsigned"
    uav_id: int
    link: str


@dataclass(frozen=True)
class AutopilotLinkLost(Event):
    """No autopilot message since ``last_rx_s`` (mission time, s) for longer than ``failsafe.autopilot_timeout_s``."""

    kind: ClassVar[str] = "autopilot-link-lost"
    uav_id: int
    last_rx_s: float


@dataclass(frozen=True)
class AutopilotLinkRestored(Event):
    """The autopilot link is back after ``lost_s`` s."""

    kind: ClassVar[str] = "autopilot-link-restored"
    uav_id: int
    lost_s: float


@dataclass(frozen=True)
class AutopilotMode(Event):
    """The autopilot's HEARTBEAT mode changed to ``mode`` (name); ``armed`` as in that HEARTBEAT."""

    kind: ClassVar[str] = "autopilot-mode"
    uav_id: int
    mode: str | None
    armed: bool


@dataclass(frozen=True)
class AutopilotArmed(Event):
    """The autopilot's armed state changed to ``armed``."""

    kind: ClassVar[str] = "autopilot-armed"
    uav_id: int
    armed: bool


@dataclass(frozen=True)
class ModeRequest(Event):
    """The authority asked the autopilot for mode ``mode``."""

    kind: ClassVar[str] = "mode-request"
    uav_id: int
    mode: str


@dataclass(frozen=True)
class GuidedLost(Event):
    """The autopilot left GUIDED/OFFBOARD (to ``mode``) by the timeout fallback: authority suspended (issue 8)."""

    kind: ClassVar[str] = "guided-lost"
    uav_id: int
    mode: str | None


@dataclass(frozen=True)
class GuidedRestored(Event):
    """Authority retaken after ``out_of_guided_s`` s out of GUIDED/OFFBOARD."""

    kind: ClassVar[str] = "guided-restored"
    uav_id: int
    out_of_guided_s: float


@dataclass(frozen=True)
class MuavLost(Event):
    """No VFT from the MUAV for longer than ``failsafe.muav_timeout_s``; last VFT of mission time ``last_vft_s``."""

    kind: ClassVar[str] = "muav-lost"
    uav_id: int
    last_vft_s: float


@dataclass(frozen=True)
class MuavRestored(Event):
    """VFTs from the MUAV again after ``lost_s`` s; ``loitered``: the VFT hold had expired meanwhile."""

    kind: ClassVar[str] = "muav-restored"
    uav_id: int
    lost_s: float
    loitered: bool


@dataclass(frozen=True)
class VftHoldExpired(Event):
    """The last VFT is older than ``failsafe.vft_hold_s``: the companion commands ``action`` (e.g. ``"LOITER"``)."""

    kind: ClassVar[str] = "vft-hold-expired"
    uav_id: int
    action: str


@dataclass(frozen=True)
class PositionSource(Event):
    """The navigation fix now comes from MAVLink message ``message`` (e.g. ``"GLOBAL_POSITION_INT"``)."""

    kind: ClassVar[str] = "position-source"
    uav_id: int
    message: str


@dataclass(frozen=True)
class StreamShortfall(Event):
    """An autopilot stream arrives below its requested rate (``what``: the shortfall's description)."""

    kind: ClassVar[str] = "stream-shortfall"
    uav_id: int
    what: str


@dataclass(frozen=True)
class LateCycle(Event):
    """Diagnostics: a real-time cycle longer than its period; the stage durations, s (wall clock)."""

    kind: ClassVar[str] = "late-cycle"
    uav_id: int
    state_sense_s: float
    wait_mesh_s: float
    guidance_s: float
    tick_age_s: float


@dataclass(frozen=True)
class AvoidStart(Event):
    """The avoidance velocity became active (the predicted closest approach is inside the threshold)."""

    kind: ClassVar[str] = "avoid-start"
    uav_id: int


@dataclass(frozen=True)
class AvoidEnd(Event):
    """The avoidance velocity is no longer active."""

    kind: ClassVar[str] = "avoid-end"
    uav_id: int


@dataclass(frozen=True)
class LabelFreeScan(Event):
    """One sensing instant of the label-free chain (``[sensing] labels = "label-free"``): detection
    counts (all sensors), what the friend and track gates took, births, confirmed tracks, and the
    metrics' view (confirmed tracks matched to no obstacle / on a friend); CPU times in ms.
    ``lists``: the DETECTIONS lists the MUAV received for this scan; ``lists_lost``: those of the
    present UAVs that a link dropped or delayed past the scan, replaced by an empty list at the UAV's
    STATE (its friend echo still gated; -1: not counted, the in-process runner)."""

    kind: ClassVar[str] = "labelfree-scan"
    detections: int
    friend_gated: int
    track_gated: int
    births: int
    unused: int
    confirmed: int
    unmatched_confirmed: int
    confirmed_ids: tuple
    matched_ids: tuple
    friend_confirmed: int
    detect_cpu_ms: float
    association_cpu_ms: float
    lists: int = -1
    lists_lost: int = -1


#: every typed event kind -> its record class
KINDS: dict[str, type[Event]] = {c.kind: c for c in (
    Collision, GroundImpact, ReportsLost, ReportsRestored, UavDropped, Reallocate, VfeoError, Vfeo,
    VfeoRejected, UavReleased, UavEngaged, TrackUnpublishable, AutopilotLinkUnsigned, AutopilotLinkLost, AutopilotLinkRestored,
    AutopilotMode, AutopilotArmed, ModeRequest, GuidedLost, GuidedRestored, MuavLost, MuavRestored,
    VftHoldExpired, PositionSource, StreamShortfall, LateCycle, AvoidStart, AvoidEnd, LabelFreeScan)}
