"""Missions of the SITL autopilot: the MAVLink mission protocol and the AUTO sequencer.

No sockets, no physics. :class:`MissionProtocol` answers the mission microservice
(https://mavlink.io/en/services/mission.html) for ``mission_type`` MISSION:

* upload: ``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` (seq 0..n-1) <- ``MISSION_ITEM_INT``
  (or legacy ``MISSION_ITEM``) -> ``MISSION_ACK``; a missing item is re-requested every
  :data:`UPLOAD_RETRY_US`, the upload is cancelled (``MAV_MISSION_OPERATION_CANCELLED``)
  after :data:`UPLOAD_MAX_RETRIES`; the stored mission changes only on a complete upload;
* download: ``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT``; ``MISSION_REQUEST(_INT)`` ->
  ``MISSION_ITEM(_INT)``; ``MISSION_CLEAR_ALL``; ``MISSION_SET_CURRENT``.
Fence and rally types are answered with count 0 (download) and ``MAV_MISSION_UNSUPPORTED``
(upload).

As in ArduPilot, item 0 is home and is never flown; AUTO starts at item 1 (or the item
set current). :class:`MissionProtocol` also holds the AUTO sequencer state (``current``,
the previous leg point); the surface decides what "reached" means with
:func:`waypoint_reached`.

Items are checked on upload: frames GLOBAL / GLOBAL_RELATIVE_ALT (and their _INT forms)
only (``MAV_MISSION_UNSUPPORTED_FRAME``), latitude/longitude finite and in range
(``MAV_MISSION_INVALID_PARAM5_X`` / ``_PARAM6_Y``), altitude finite (``_PARAM7``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

#: Largest mission accepted (items, home included).
MAX_ITEMS: int = 500
#: Re-request a missing upload item after this long (us), at most this many times.
UPLOAD_RETRY_US: int = 1_000_000
UPLOAD_MAX_RETRIES: int = 5

#: Frames with an altitude relative to home / above mean sea level.
RELATIVE_FRAMES: frozenset[int] = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
AMSL_FRAMES: frozenset[int] = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
#: Frames of items without a position (DO_* commands).
MISSION_FRAME: int = mavlink.MAV_FRAME_MISSION

#: Navigation commands AUTO flies; other commands are stored and skipped (counted).
NAV_WAYPOINT: int = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_UNLIM: int = mavlink.MAV_CMD_NAV_LOITER_UNLIM
NAV_RTL: int = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_TAKEOFF: int = mavlink.MAV_CMD_NAV_TAKEOFF
FLOWN_COMMANDS: frozenset[int] = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_RTL, NAV_TAKEOFF})
#: Commands that carry no position (frame not checked).
POSITIONLESS_COMMANDS: frozenset[int] = frozenset({NAV_RTL})


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item: degrees, metres; ``alt_m`` in the item's ``frame``."""

    seq: int
    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    lat_deg: float
    lon_deg: float
    alt_m: float

    @property
    def has_position(self) -> bool:
        return self.frame in RELATIVE_FRAMES or self.frame in AMSL_FRAMES


def item_from_message(msg) -> MissionItem:
    """A :class:`MissionItem` from MISSION_ITEM_INT (x, y: deg * 1e7) or MISSION_ITEM (deg)."""
    if msg.get_type() == "MISSION_ITEM_INT":
        lat, lon = msg.x / 1e7, msg.y / 1e7
    else:
        lat, lon = float(msg.x), float(msg.y)
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.autocontinue),
                       float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                       lat, lon, float(msg.z))


def check_item(item: MissionItem) -> int:
    """``MAV_MISSION_ACCEPTED`` or the MAV_MISSION_RESULT that refuses ``item``."""
    M = mavlink
    if item.command in POSITIONLESS_COMMANDS or (item.frame == MISSION_FRAME and item.command not in FLOWN_COMMANDS):
        return M.MAV_MISSION_ACCEPTED
    if not item.has_position:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if not (math.isfinite(item.lat_deg) and abs(item.lat_deg) <= 90.0):
        return M.MAV_MISSION_INVALID_PARAM5_X
    if not (math.isfinite(item.lon_deg) and abs(item.lon_deg) <= 180.0):
        return M.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(item.alt_m):
        return M.MAV_MISSION_INVALID_PARAM7
    return M.MAV_MISSION_ACCEPTED


def waypoint_reached(position_en_m: tuple[float, float], prev_en_m: tuple[float, float],
                     target_en_m: tuple[float, float], radius_m: float) -> bool:
    """ArduPlane's rule: within ``radius_m`` (WP_RADIUS) of the target horizontally, or past
    the line through the target perpendicular to the leg ``prev -> target`` (E, N m)."""
    dx, dy = position_en_m[0] - target_en_m[0], position_en_m[1] - target_en_m[1]
    if math.hypot(dx, dy) <= radius_m:
        return True
    lx, ly = target_en_m[0] - prev_en_m[0], target_en_m[1] - prev_en_m[1]
    if math.hypot(lx, ly) < 1e-6:
        return False
    return dx * lx + dy * ly > 0.0


@dataclass
class _Upload:
    sysid: int
    compid: int
    count: int
    items: list
    last_request_us: int
    retries: int = 0


class MissionProtocol:
    """Stored mission, upload/download state, and the AUTO sequencer (see module doc).

    ``mav`` is the autopilot's ``pymavlink`` encoder; every handler returns the messages
    to send. ``counters`` (shared with the surface) gets ``mis_rej`` for refused or cancelled
    uploads and ``unhandled`` for items outside an upload (dropped).
    """

    def __init__(self, mav, counters: dict[str, int]) -> None:
        self.mav = mav
        self.counters = counters
        self.items: list[MissionItem] = []
        #: seq of the item AUTO flies (MISSION_CURRENT); 0 before a mission starts
        self.current: int = 0
        self.upload: _Upload | None = None
        #: mission changes (upload complete, clear): the surface restarts AUTO on a change
        self.version: int = 0

    # -------------------------------------------------------------- helpers
    def nav_seqs(self) -> list[int]:
        """Seqs (>= 1) of the items AUTO flies, in order."""
        return [it.seq for it in self.items[1:] if it.command in FLOWN_COMMANDS]

    def has_mission(self) -> bool:
        return bool(self.nav_seqs())

    def first_nav_at_or_after(self, seq: int) -> int | None:
        return next((s for s in self.nav_seqs() if s >= seq), None)

    def _ack(self, ts: int, tc: int, result: int, mission_type: int = 0):
        return self.mav.mission_ack_encode(ts, tc, result, mission_type)

    def _request(self, up: _Upload, seq: int):
        return self.mav.mission_request_int_encode(up.sysid, up.compid, seq, 0)

    # -------------------------------------------------------------- upload
    def on_count(self, msg, now_us: int) -> list:
        ts, tc = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype != mavlink.MAV_MISSION_TYPE_MISSION:
            return [self._ack(ts, tc, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        n = int(msg.count)
        if n > MAX_ITEMS:
            self.counters["mis_rej"] += 1
            return [self._ack(ts, tc, mavlink.MAV_MISSION_NO_SPACE)]
        if n == 0:
            self._replace([])
            return [self._ack(ts, tc, mavlink.MAV_MISSION_ACCEPTED)]
        self.upload = _Upload(ts, tc, n, [], now_us)
        return [self._request(self.upload, 0)]

    def on_item(self, msg, now_us: int) -> list:
        """An upload item; also returns [] for guided (current == 2) items: the surface handles those."""
        up = self.upload
        ts, tc = msg.get_srcSystem(), msg.get_srcComponent()
        if up is None or (ts, tc) != (up.sysid, up.compid) or int(getattr(msg, "mission_type", 0)) != 0:
            self.counters["unhandled"] += 1  # no upload from this sender: dropped and counted
            return []
        seq = int(msg.seq)
        want = len(up.items)
        if seq != want:  # duplicate or out of order: ask again for the one we need
            self.counters["unhandled"] += 1
            return [self._request(up, want)] if seq > want else []
        item = item_from_message(msg)
        result = check_item(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self.upload = None
            self.counters["mis_rej"] += 1
            return [self._ack(ts, tc, result)]
        up.items.append(item)
        up.last_request_us, up.retries = now_us, 0
        if len(up.items) < up.count:
            return [self._request(up, len(up.items))]
        self.upload = None
        self._replace(up.items)
        return [self._ack(ts, tc, mavlink.MAV_MISSION_ACCEPTED)]

    def tick(self, now_us: int) -> list:
        """Re-request a missing upload item; cancel a stalled upload (no wait is unbounded)."""
        up = self.upload
        if up is None or now_us - up.last_request_us < UPLOAD_RETRY_US:
            return []
        if up.retries >= UPLOAD_MAX_RETRIES:
            self.upload = None
            self.counters["mis_rej"] += 1
            return [self._ack(up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED)]
        up.retries += 1
        up.last_request_us = now_us
        return [self._request(up, len(up.items))]

    def _replace(self, items: list[MissionItem]) -> None:
        self.items = list(items)
        self.current = 0
        self.version += 1

    # -------------------------------------------------------------- download / misc
    def on_request_list(self, msg) -> list:
        ts, tc = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", 0))
        n = len(self.items) if mtype == mavlink.MAV_MISSION_TYPE_MISSION else 0
        return [self.mav.mission_count_encode(ts, tc, n, mtype)]

    def on_request(self, msg) -> list:
        ts, tc = msg.get_srcSystem(), msg.get_srcComponent()
        seq = int(msg.seq)
        if int(getattr(msg, "mission_type", 0)) != 0 or not 0 <= seq < len(self.items):
            return [self._ack(ts, tc, mavlink.MAV_MISSION_INVALID_SEQUENCE, int(getattr(msg, "mission_type", 0)))]
        it = self.items[seq]
        current = 1 if seq == self.current else 0
        if msg.get_type() == "MISSION_REQUEST":
            return [self.mav.mission_item_encode(ts, tc, seq, it.frame, it.command, current, it.autocontinue,
                                                 it.param1, it.param2, it.param3, it.param4,
                                                 it.lat_deg, it.lon_deg, it.alt_m, 0)]
        return [self.mav.mission_item_int_encode(ts, tc, seq, it.frame, it.command, current, it.autocontinue,
                                                 it.param1, it.param2, it.param3, it.param4,
                                                 int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)),
                                                 it.alt_m, 0)]

    def on_clear_all(self, msg) -> list:
        ts, tc = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype == mavlink.MAV_MISSION_TYPE_MISSION:
            self.upload = None
            self._replace([])
        return [self._ack(ts, tc, mavlink.MAV_MISSION_ACCEPTED, mtype)]

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: fly ``seq`` next (False if no such item)."""
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        return True

    def current_message(self):
        """MISSION_CURRENT of the sequencer (seq, total items)."""
        return self.mav.mission_current_encode(self.current, len(self.items))


# ------------------------------------------------------------------ AUTO sequencer
@dataclass(frozen=True)
class AutoLeg:
    """The leg AUTO flies: item ``seq`` (``command``), from ``from_en_m`` (E, N m) to
    ``to_enu_m`` (E, N, U m, the mission's ENU frame)."""

    seq: int
    command: int
    from_en_m: tuple[float, float]
    to_enu_m: tuple[float, float, float]


class AutoSequencer:
    """Which item AUTO flies and when it moves on (ArduPlane-like; see :func:`waypoint_reached`).

    ``to_enu(item)`` gives the item's position in the mission ENU frame (the surface owns
    the geodetic conversion and home). Events returned by :meth:`update`:
    ``("reached", seq)`` (MISSION_ITEM_REACHED), ``("rtl", seq)`` (an RTL item: switch to
    RTL), ``("complete", seq)`` (the last item was reached: ArduPlane then flies RTL).
    """

    def __init__(self, mission: MissionProtocol, to_enu) -> None:
        self.mission = mission
        self.to_enu = to_enu
        self.leg: AutoLeg | None = None

    def _leg_to(self, seq: int | None, from_en_m: tuple[float, float]) -> AutoLeg | None:
        if seq is None:
            return None
        item = self.mission.items[seq]
        self.mission.current = seq
        to = (from_en_m[0], from_en_m[1], 0.0) if item.command == NAV_RTL else tuple(
            float(v) for v in self.to_enu(item))
        return AutoLeg(seq, item.command, from_en_m, to)

    def start(self, position_enu_m) -> bool:
        """Begin (or resume at ``mission.current``) from the aircraft's position; False: no mission."""
        here = (float(position_enu_m[0]), float(position_enu_m[1]))
        seq = self.mission.first_nav_at_or_after(max(1, self.mission.current))
        if seq is None:  # resuming past the end restarts the mission, as ArduPlane does
            seq = self.mission.first_nav_at_or_after(1)
        self.leg = self._leg_to(seq, here)
        return self.leg is not None

    def update(self, position_enu_m, radius_m: float) -> list[tuple[str, int]]:
        """Advance when the leg's end is reached; returns the events (see class doc)."""
        leg = self.leg
        if leg is None:
            return []
        if leg.command == NAV_RTL:
            self.leg = None
            return [("rtl", leg.seq)]
        if leg.command == NAV_LOITER_UNLIM:
            return []
        here = (float(position_enu_m[0]), float(position_enu_m[1]))
        if not waypoint_reached(here, leg.from_en_m, leg.to_enu_m[:2], radius_m):
            return []
        events = [("reached", leg.seq)]
        nxt = self.mission.first_nav_at_or_after(leg.seq + 1)
        if nxt is None:
            self.leg = None
            events.append(("complete", leg.seq))
            return events
        self.leg = self._leg_to(nxt, (leg.to_enu_m[0], leg.to_enu_m[1]))
        return events
