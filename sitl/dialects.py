"""Autopilot dialects of the SITL autopilot: how modes look on the wire and how the
companion's mode (GUIDED / OFFBOARD) is entered and left.

No sockets, no physics, no pymavlink. The surface keeps one internal mode number (the
ArduPlane ``Mode::Number``, :mod:`sitl.mavlink_surface`) and asks the dialect to encode
it in the HEARTBEAT's ``custom_mode`` and to decode SET_MODE / DO_SET_MODE requests.

``ardupilot`` (default): ArduPlane's numbers unchanged, ``MAV_AUTOPILOT_ARDUPILOTMEGA``.

``px4``: **PX4's documented fixed-wing offboard behaviour, emulated; this is not PX4.**
Sources (see docs/sitl-autopilot.md): PX4 user guide "Offboard Mode (Fixed-wing)",
parameter reference (COM_OF_LOSS_T, COM_OBL_RC_ACT), ``px4_custom_mode.h``.

* ``custom_mode = main << 16 | sub << 24`` (main mode in bits 16-23, sub mode in 24-31);
  ``MAV_AUTOPILOT_PX4`` in the heartbeat. Modes flown: MANUAL (main 1), POSCTL (3; flown
  as wings level holding altitude and airspeed, like FBWA without sticks), AUTO.LOITER
  (4/3), AUTO.RTL (4/5), AUTO.MISSION (4/4), OFFBOARD (6; the internal GUIDED).
* OFFBOARD is refused (``MAV_RESULT_TEMPORARILY_REJECTED``) unless setpoints have been
  streaming above :data:`OFFBOARD_MIN_RATE_HZ` (the last :data:`OFFBOARD_MIN_SETPOINTS`
  setpoints, the newest within one period of now).
* In OFFBOARD, no setpoint for ``COM_OF_LOSS_T`` s (default 1 s) triggers the
  ``COM_OBL_RC_ACT`` action: 0 Position (POSCTL), 2 Manual, 3 Return (AUTO.RTL),
  5 Hold (AUTO.LOITER); 1 Altitude, 4 Land, 6 Terminate and 7 Disarm are not emulated
  and fall back to Hold (the STATUSTEXT says so).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

# internal mode numbers (ArduPlane's, the same as sitl.mavlink_surface.MODE_*)
_MANUAL, _FBWA, _AUTO, _RTL, _LOITER, _GUIDED = 0, 5, 10, 11, 12, 15

#: MAV_AUTOPILOT values (MAVLink common.xml).
MAV_AUTOPILOT_ARDUPILOTMEGA: int = 3
MAV_AUTOPILOT_PX4: int = 12

#: PX4 main modes (px4_custom_mode.h) and AUTO sub modes.
PX4_MAIN_MANUAL: int = 1
PX4_MAIN_ALTCTL: int = 2
PX4_MAIN_POSCTL: int = 3
PX4_MAIN_AUTO: int = 4
PX4_MAIN_OFFBOARD: int = 6
PX4_MAIN_STABILIZED: int = 7
PX4_SUB_AUTO_LOITER: int = 3
PX4_SUB_AUTO_MISSION: int = 4
PX4_SUB_AUTO_RTL: int = 5

#: OFFBOARD needs setpoints faster than this (Hz), judged over this many setpoints.
OFFBOARD_MIN_RATE_HZ: float = 2.0
OFFBOARD_MIN_SETPOINTS: int = 3


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode``: ``main`` in bits 16-23, ``sub`` in bits 24-31."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode must be 0..255, got {main}/{sub}")
    return (main << 16) | (sub << 24)


def px4_split(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode``."""
    c = int(custom_mode)
    return (c >> 16) & 0xFF, (c >> 24) & 0xFF


#: internal mode -> (PX4 main, sub) and the PX4 name (as QGroundControl shows it).
PX4_MODES: dict[int, tuple[int, int, str]] = {
    _MANUAL: (PX4_MAIN_MANUAL, 0, "MANUAL"),
    _FBWA: (PX4_MAIN_POSCTL, 0, "POSCTL"),
    _LOITER: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER, "AUTO.LOITER"),
    _RTL: (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL, "AUTO.RTL"),
    _AUTO: (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION, "AUTO.MISSION"),
    _GUIDED: (PX4_MAIN_OFFBOARD, 0, "OFFBOARD"),
}

#: COM_OBL_RC_ACT value -> internal mode of the fallback (values not here: Hold).
PX4_LOSS_ACTIONS: dict[int, int] = {0: _FBWA, 2: _MANUAL, 3: _RTL, 5: _LOITER}


@dataclass(frozen=True)
class Dialect:
    """How one autopilot family shows modes (see module doc)."""

    name: str
    autopilot: int
    #: the mode the companion flies in (internal number; GUIDED for both)
    companion_mode: int = _GUIDED

    def encode(self, mode: int) -> int:
        """HEARTBEAT ``custom_mode`` of internal ``mode``."""
        if self.name == "px4":
            main, sub, _ = PX4_MODES[mode]
            return px4_custom_mode(main, sub)
        return int(mode)

    def decode(self, custom_mode: int) -> int | None:
        """Internal mode of a requested ``custom_mode``; None if not flown."""
        if self.name == "px4":
            main, sub = px4_split(custom_mode)
            return self.decode_main_sub(main, sub)
        return int(custom_mode)

    def decode_main_sub(self, main: int, sub: int) -> int | None:
        """PX4 DO_SET_MODE form (param2 main, param3 sub); AUTO without a sub mode is MISSION."""
        if main == PX4_MAIN_AUTO and sub == 0:
            sub = PX4_SUB_AUTO_MISSION
        for mode, (m, s, _) in PX4_MODES.items():
            if m == main and (s == sub or main != PX4_MAIN_AUTO):
                return mode
        return None

    def mode_name(self, mode: int, arduplane_name: str) -> str:
        return PX4_MODES[mode][2] if self.name == "px4" and mode in PX4_MODES else arduplane_name


ARDUPILOT = Dialect("ardupilot", MAV_AUTOPILOT_ARDUPILOTMEGA)
PX4 = Dialect("px4", MAV_AUTOPILOT_PX4)
DIALECTS: dict[str, Dialect] = {"ardupilot": ARDUPILOT, "px4": PX4}


class OffboardSignal:
    """PX4's "offboard control signal": setpoint arrival times and the two rules on them."""

    def __init__(self, min_rate_hz: float = OFFBOARD_MIN_RATE_HZ, n: int = OFFBOARD_MIN_SETPOINTS) -> None:
        if not (min_rate_hz > 0 and n >= 2):
            raise ValueError("min_rate_hz must be > 0 and n >= 2")
        self.max_gap_us = int(round(1e6 / min_rate_hz))
        self.times_us: deque[int] = deque(maxlen=n)

    def setpoint(self, now_us: int) -> None:
        """A valid setpoint arrived (in any mode: PX4 tracks the signal before OFFBOARD)."""
        self.times_us.append(int(now_us))

    def streaming(self, now_us: int) -> bool:
        """True if the last ``n`` setpoints came faster than ``min_rate_hz`` and the newest is
        within one period of ``now_us`` (PX4: "already receiving a stream ... > 2 Hz")."""
        t = self.times_us
        if len(t) < t.maxlen or now_us - t[-1] >= self.max_gap_us:
            return False
        return all(b - a < self.max_gap_us for a, b in zip(list(t)[:-1], list(t)[1:]))

    def lost(self, now_us: int, loss_timeout_us: int) -> bool:
        """No setpoint for ``loss_timeout_us`` (COM_OF_LOSS_T)."""
        return not self.times_us or now_us - self.times_us[-1] >= loss_timeout_us
