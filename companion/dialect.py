"""Autopilot dialects (issue 12 item 5): what differs between ArduPlane and PX4 for a companion.

Pure: no I/O. pymavlink is imported only for its mode tables and enum constants (never a
connection). A dialect answers:

* ``custom_mode`` <-> mode name (HEARTBEAT.custom_mode, dialect-independent names such as
  ``"GUIDED"``, ``"OFFBOARD"``, ``"RTL"``, ``"LOITER"``);
* the companion's mode (ArduPlane ``GUIDED``, PX4 ``OFFBOARD``) and how it is entered
  (PX4: a setpoint stream above 2 Hz must already be arriving, and PX4 enables offboard only
  after receiving it for about a second);
* which modes are the autopilot's own fallback when the companion's setpoints stop
  (ArduPlane guided timeout, ``GUID_TIMEOUT`` 3 s; PX4 ``COM_OF_LOSS_T`` then ``COM_OBL_RC_ACT``);
* setpoint rates;
* the fields of the ``COMMAND_LONG(MAV_CMD_DO_SET_MODE)`` / ``SET_MODE`` that request a mode.

ArduPlane's table is pymavlink's ``mavutil.mode_mapping_apm`` (not a copy). PX4's custom_mode
packs the main mode in bits 16-23 and the sub mode in bits 24-31 (``px4_custom_mode.h``;
pymavlink's ``PX4_CUSTOM_MAIN_MODE_*`` / ``PX4_CUSTOM_SUB_MODE_*`` constants, OFFBOARD = main 6).

Deviation (ArduPlane): real ArduPlane stays in GUIDED after its guided timeout and loiters
about the guided point; the Skyweave SITL autopilot switches to LOITER so the fallback shows
in the HEARTBEAT. ``fallback_modes`` of the ardupilot dialect is therefore ``{"LOITER"}``;
on a real ArduPlane the fallback is invisible in the mode and nothing has to be retaken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as _mav

__all__ = ["ModeRequest", "AutopilotDialect", "ardupilot", "px4", "dialect", "DIALECTS",
           "PX4_OBL_RC_ACT_MODES", "px4_custom_mode", "px4_main_sub"]

#: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: the base_mode flag that says custom_mode is meant.
CUSTOM_MODE_ENABLED: int = int(_mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
#: MAV_MODE_FLAG_SAFETY_ARMED: the HEARTBEAT base_mode bit that says the vehicle is armed.
SAFETY_ARMED: int = int(_mav.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class ModeRequest:
    """The fields that request a mode (built here, sent by the link).

    ``COMMAND_LONG``: ``command`` = MAV_CMD_DO_SET_MODE (176), ``param1`` = base mode flags
    (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), ``param2`` = custom mode (ArduPilot: the mode number;
    PX4: the main mode), ``param3`` = PX4 sub mode (0 for ArduPilot).
    ``SET_MODE`` (deprecated message, still accepted by both): ``base_mode``, ``custom_mode``
    (the full 32-bit custom_mode).
    """

    mode: str
    command: int
    param1: float
    param2: float
    param3: float
    base_mode: int
    custom_mode: int


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode from main / sub mode: ``main << 16 | sub << 24`` (uint32)."""
    if not (0 <= int(main) <= 255 and 0 <= int(sub) <= 255):
        raise ValueError(f"px4_custom_mode: main {main} / sub {sub} must be in 0..255")
    return (int(main) << 16) | (int(sub) << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode (bits 16-23, 24-31)."""
    c = int(custom_mode) & 0xFFFFFFFF
    return (c >> 16) & 0xFF, (c >> 24) & 0xFF


_M = mavutil
#: PX4 fixed-wing mode names -> (main, sub). AUTO modes are told apart by the sub mode.
_PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (_M.PX4_CUSTOM_MAIN_MODE_MANUAL, 0),
    "STABILIZED": (_M.PX4_CUSTOM_MAIN_MODE_STABILIZED, 0),
    "ACRO": (_M.PX4_CUSTOM_MAIN_MODE_ACRO, 0),
    "ALTCTL": (_M.PX4_CUSTOM_MAIN_MODE_ALTCTL, 0),
    "POSCTL": (_M.PX4_CUSTOM_MAIN_MODE_POSCTL, 0),
    "OFFBOARD": (_M.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0),
    "TAKEOFF": (_M.PX4_CUSTOM_MAIN_MODE_AUTO, _M.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF),
    "LOITER": (_M.PX4_CUSTOM_MAIN_MODE_AUTO, _M.PX4_CUSTOM_SUB_MODE_AUTO_LOITER),     # "Hold"
    "MISSION": (_M.PX4_CUSTOM_MAIN_MODE_AUTO, _M.PX4_CUSTOM_SUB_MODE_AUTO_MISSION),
    "RTL": (_M.PX4_CUSTOM_MAIN_MODE_AUTO, _M.PX4_CUSTOM_SUB_MODE_AUTO_RTL),
    "LAND": (_M.PX4_CUSTOM_MAIN_MODE_AUTO, _M.PX4_CUSTOM_SUB_MODE_AUTO_LAND),
}
_PX4_AUTO = int(_M.PX4_CUSTOM_MAIN_MODE_AUTO)

#: PX4 ``COM_OBL_RC_ACT`` (offboard loss action with RC available) -> the mode it falls back to
#: (None: terminate / disarm, no flight mode). PX4 parameter reference: 0 Position, 1 Altitude,
#: 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm.
PX4_OBL_RC_ACT_MODES: dict[int, str | None] = {0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "RTL", 4: "LAND",
                                               5: "LOITER", 6: None, 7: None}


@dataclass(frozen=True)
class AutopilotDialect:
    """One autopilot family, as the companion sees it (immutable; build with :func:`dialect`).

    ``modes``: name -> custom_mode (uint32). ``companion_mode``: the mode in which the autopilot
    follows the companion's SET_ATTITUDE_TARGET. ``prestream_required``: setpoints must already
    stream at ``prestream_min_rate_hz`` (strictly above) for ``prestream_min_s`` before the switch
    is requested. ``setpoint_timeout_s``: no setpoint this long -> the autopilot falls back to one
    of ``fallback_modes``. ``setpoint_rate_hz``: the rate the companion should send at (Hz).
    """

    name: str
    autopilot_type: int                     #: HEARTBEAT.autopilot (MAV_AUTOPILOT_*)
    modes: dict[str, int]
    companion_mode: str
    fallback_modes: frozenset[str]
    prestream_required: bool
    prestream_min_rate_hz: float
    prestream_min_s: float
    setpoint_timeout_s: float
    setpoint_rate_hz: float
    _by_number: dict[int, str] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.companion_mode not in self.modes:
            raise ValueError(f"dialect {self.name}: companion mode {self.companion_mode!r} not in its mode table")
        object.__setattr__(self, "_by_number", {v: k for k, v in self.modes.items()})

    # ----------------------------------------------------------- custom_mode <-> name
    def mode_name(self, custom_mode: int) -> str:
        """HEARTBEAT.custom_mode -> mode name; unknown numbers give ``"UNKNOWN(<n>)"`` (never raises).

        PX4: non-AUTO main modes ignore the sub mode bits (PX4 leaves them 0, some builds do not)."""
        c = int(custom_mode) & 0xFFFFFFFF
        if self.name == "px4":
            main, sub = px4_main_sub(c)
            c = px4_custom_mode(main, sub if main == _PX4_AUTO else 0)
        return self._by_number.get(c, f"UNKNOWN({int(custom_mode)})")

    def custom_mode(self, name: str) -> int:
        """Mode name -> custom_mode; ValueError for a name this autopilot does not have."""
        try:
            return self.modes[name.upper()]
        except KeyError:
            raise ValueError(f"dialect {self.name}: unknown mode {name!r} (known: {sorted(self.modes)})") from None

    def is_fallback(self, name: str) -> bool:
        """Whether ``name`` is a mode this autopilot falls back to on its own setpoint timeout."""
        return name in self.fallback_modes

    def setpoint_rate_problem(self, rate_hz: float) -> str | None:
        """Why sending setpoints at ``rate_hz`` (Hz) would not hold this autopilot in the companion's
        mode (None: it would). PX4: strictly above ``prestream_min_rate_hz`` (2 Hz); both: a gap
        (1 / rate) shorter than ``setpoint_timeout_s``."""
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            return f"setpoint rate must be a finite number > 0 Hz, got {rate_hz!r}"
        if self.prestream_required and not rate_hz > self.prestream_min_rate_hz:
            return (f"{self.name}: setpoints at {rate_hz:g} Hz, {self.companion_mode} needs more than "
                    f"{self.prestream_min_rate_hz:g} Hz")
        if 1.0 / rate_hz >= self.setpoint_timeout_s:
            return (f"{self.name}: setpoints every {1.0 / rate_hz:g} s, the autopilot falls back after "
                    f"{self.setpoint_timeout_s:g} s")
        return None

    # ----------------------------------------------------------- requesting a mode
    def mode_request(self, name: str) -> ModeRequest:
        """The DO_SET_MODE / SET_MODE fields that request mode ``name`` (see :class:`ModeRequest`)."""
        c = self.custom_mode(name)
        if self.name == "px4":
            main, sub = px4_main_sub(c)
            p2, p3 = float(main), float(sub)
        else:
            p2, p3 = float(c), 0.0
        return ModeRequest(mode=name.upper(), command=int(_mav.MAV_CMD_DO_SET_MODE), param1=float(CUSTOM_MODE_ENABLED),
                           param2=p2, param3=p3, base_mode=CUSTOM_MODE_ENABLED, custom_mode=c)

    def mode_from_command(self, param1: float, param2: float, param3: float) -> str | None:
        """Inverse of :meth:`mode_request` (what an autopilot makes of a DO_SET_MODE); None if the
        custom-mode flag is not set or the mode is unknown."""
        if not int(param1) & CUSTOM_MODE_ENABLED:
            return None
        c = px4_custom_mode(int(param2), int(param3)) if self.name == "px4" else int(param2)
        n = self.mode_name(c)
        return None if n.startswith("UNKNOWN") else n


def ardupilot(*, guid_timeout_s: float = 3.0, setpoint_rate_hz: float = 10.0) -> AutopilotDialect:
    """ArduPlane: GUIDED (15) takes SET_ATTITUDE_TARGET; each input holds ``GUID_TIMEOUT`` (3 s),
    then the Skyweave SITL falls back to LOITER (real ArduPlane: loiters in GUIDED). No pre-stream."""
    modes = {name: int(num) for num, name in mavutil.mode_mapping_apm.items()}
    return AutopilotDialect(name="ardupilot", autopilot_type=int(_mav.MAV_AUTOPILOT_ARDUPILOTMEGA), modes=modes,
                            companion_mode="GUIDED", fallback_modes=frozenset({"LOITER"}), prestream_required=False,
                            prestream_min_rate_hz=0.0, prestream_min_s=0.0, setpoint_timeout_s=float(guid_timeout_s),
                            setpoint_rate_hz=float(setpoint_rate_hz))


def px4(*, com_of_loss_t_s: float = 1.0, com_obl_rc_act: int = 0, setpoint_rate_hz: float = 10.0,
        prestream_min_s: float = 1.0) -> AutopilotDialect:
    """PX4 fixed wing: OFFBOARD (main 6). Setpoints must stream above 2 Hz before the switch (PX4
    enables offboard after about 1 s of them: ``prestream_min_s``); after ``COM_OF_LOSS_T`` (default
    1 s) without them it runs ``COM_OBL_RC_ACT`` (default 0: Position mode)."""
    if com_obl_rc_act not in PX4_OBL_RC_ACT_MODES:
        raise ValueError(f"px4: COM_OBL_RC_ACT {com_obl_rc_act} not in {sorted(PX4_OBL_RC_ACT_MODES)}")
    fb = PX4_OBL_RC_ACT_MODES[com_obl_rc_act]
    modes = {name: px4_custom_mode(m, s) for name, (m, s) in _PX4_MODES.items()}
    return AutopilotDialect(name="px4", autopilot_type=int(_mav.MAV_AUTOPILOT_PX4), modes=modes,
                            companion_mode="OFFBOARD", fallback_modes=frozenset({fb} if fb else ()),
                            prestream_required=True, prestream_min_rate_hz=2.0, prestream_min_s=float(prestream_min_s),
                            setpoint_timeout_s=float(com_of_loss_t_s), setpoint_rate_hz=float(setpoint_rate_hz))


DIALECTS: tuple[str, ...] = ("ardupilot", "px4")


def dialect(name: str, **kw) -> AutopilotDialect:
    """``"ardupilot"`` (default of ``--autopilot``) or ``"px4"``; keyword arguments go to the builder."""
    if name == "ardupilot":
        return ardupilot(**kw)
    if name == "px4":
        return px4(**kw)
    raise ValueError(f"autopilot: unknown dialect {name!r} (choose from {', '.join(DIALECTS)})")
