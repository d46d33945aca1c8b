"""MAVLink identity and hygiene of the companion's link (issue 12 item 2), mixed into
:class:`companion.link.AutopilotLink`: the autopilot's mode / armed flag from its own HEARTBEAT
only, our 1 Hz HEARTBEAT, stream requests and their verification, the EKF origin / home, and the
engage / disengage requests addressed to the companion. No math; pymavlink only through the
link's ``self.mav`` / ``self._send``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.dialect import SAFETY_ARMED, AutopilotDialect, ardupilot
from companion.streams import DATA_STREAM_OF, RateMeter, StreamShortfall, message_interval_us, stream_shortfalls
from companion.geodetic import origin_from_mavlink

log = logging.getLogger("companion.link")

COMPANION_COMPID: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER       #: 191; the system id is the aircraft's
AUTOPILOT_COMPID: int = mavlink.MAV_COMP_ID_AUTOPILOT1              #: 1
#: HEARTBEAT types that are never the autopilot (their mode / armed flag are not the aircraft's)
NOT_AUTOPILOT_TYPES: frozenset[int] = frozenset({
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_CAMERA,
    mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_ANTENNA_TRACKER, mavlink.MAV_TYPE_FLARM, mavlink.MAV_TYPE_SERVO,
    mavlink.MAV_TYPE_ODID, mavlink.MAV_TYPE_BATTERY, mavlink.MAV_TYPE_PARACHUTE, mavlink.MAV_TYPE_LOG,
    mavlink.MAV_TYPE_OSD, mavlink.MAV_TYPE_IMU, mavlink.MAV_TYPE_GPS, mavlink.MAV_TYPE_WINCH,
    mavlink.MAV_TYPE_GENERIC})
#: own HEARTBEAT period, s (1 Hz)
HEARTBEAT_PERIOD_S: float = 1.0
#: the companion's engage parameter (PARAM_SET to component 191: 1 engage, 0 disengage)
ENGAGE_PARAM: str = "SKW_ENGAGE"


@dataclass(frozen=True)
class CompanionRequest:
    """An engage (``engage=True``) / disengage request addressed to the companion: link time (s),
    ``source`` ``"command"`` (MAV_CMD_USER_1) or ``"parameter"`` (``SKW_ENGAGE``), and who sent it."""

    time_s: float
    source: str
    engage: bool
    src_system: int
    src_component: int


class LinkHygiene:
    """Mixin of :class:`companion.link.AutopilotLink` (needs its ``mav``, ``_send``, ``command``,
    ``target_system``, ``clock_s``, ``coord``, ``sim_time_s``, ``rx_rejected``)."""

    def _init_hygiene(self, dialect: AutopilotDialect | None, auto_heartbeat: bool, rate_window_s: float) -> None:
        self.armed: bool | None = None           #: its MAV_MODE_FLAG_SAFETY_ARMED (None: no HEARTBEAT yet)
        self.autopilot_type: int | None = None   #: its HEARTBEAT.type / .autopilot
        self.autopilot_family: int | None = None
        self.hb_ignored = 0                      #: HEARTBEATs of the aircraft not from its autopilot
        self.dialect = dialect or ardupilot()
        self.last_mode_ack: int | None = None    #: MAV_RESULT of the last DO_SET_MODE answer
        self.mode_from_ack = 0                   #: modes taken from an ACCEPTED DO_SET_MODE (ArduPilot)
        self.gps_origin = None                   #: GeodeticOrigin of the last GPS_GLOBAL_ORIGIN (the EKF origin)
        self.home = None                         #: GeodeticOrigin of the last HOME_POSITION
        self.companion_requests: list[CompanionRequest] = []
        self.auto_heartbeat = auto_heartbeat
        self._hb_next_s = -math.inf
        self.rates = RateMeter(rate_window_s)
        self.streams_requested: dict[str, float] = {}
        self.stream_method: dict[str, str] = {}  #: message -> "interval" / "data_stream" / "refused"
        self.monotonic = time.monotonic          #: real-time clock of the rates and the HEARTBEAT (s)

    def _observe_hygiene(self, m) -> None:
        """Mode / armed (autopilot component's HEARTBEAT only), DO_SET_MODE answers, origins, rates."""
        t = m.get_type()
        tb = getattr(m, "time_boot_ms", None)
        self.rates.add(t, self._rate_clock(), tb / 1000.0 if isinstance(tb, int) else None)
        if t == "HEARTBEAT":
            if (m.get_srcComponent() == AUTOPILOT_COMPID and m.type not in NOT_AUTOPILOT_TYPES
                    and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID):
                self.autopilot_mode = int(m.custom_mode)
                self.armed = bool(int(m.base_mode) & SAFETY_ARMED)
                self.autopilot_type, self.autopilot_family = int(m.type), int(m.autopilot)
            else:
                self.hb_ignored += 1
        elif t == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_SET_MODE and self._mode_asked is not None:
            self.last_mode_ack = int(m.result)
            # ArduPilot answers DO_SET_MODE with ACCEPTED only once set_mode() has switched the mode
            # (GCS_MAVLINK::handle_command_do_set_mode): the autopilot component's ACCEPTED is the
            # mode, one HEARTBEAT period (1 s) before the HEARTBEAT says so (issue 13 item 2: the
            # companion resumes in the cycle it learns it). Other dialects / results: the HEARTBEAT.
            if (int(m.result) == mavlink.MAV_RESULT_ACCEPTED and m.get_srcComponent() == AUTOPILOT_COMPID
                    and self.dialect.name == "ardupilot" and self.autopilot_mode is not None):
                self.autopilot_mode = int(self._mode_asked)
                self.mode_from_ack += 1
            self._mode_asked = None
        elif t in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):

            try:
                o = origin_from_mavlink(m.latitude, m.longitude, m.altitude)
            except ValueError:
                self.rx_rejected["bad_fields"] += 1
                return
            if t == "GPS_GLOBAL_ORIGIN":
                self.gps_origin = o
            else:
                self.home = o

    def request_mode_named(self, name: str) -> None:
        """DO_SET_MODE for mode ``name`` of :attr:`dialect` (fields from ``dialect.mode_request``), no waiting."""
        r = self.dialect.mode_request(name)
        self._mode_asked = r.custom_mode
        self._send(self.mav.command_long_encode(self.target_system, AUTOPILOT_COMPID, r.command, 0, r.param1,
                                                r.param2, r.param3, 0, 0, 0, 0))

    @property
    def autopilot_mode_name(self) -> str | None:
        """The autopilot's mode as a dialect-independent name (None: no HEARTBEAT from it yet)."""
        return None if self.autopilot_mode is None else self.dialect.mode_name(self.autopilot_mode)

    def _to_companion(self, m) -> bool:
        """A COMMAND_LONG / PARAM_SET addressed to this companion (system ``target_system``, component 191)."""
        return (m.get_type() in ("COMMAND_LONG", "PARAM_SET") and getattr(m, "target_system", None) == self.target_system
                and getattr(m, "target_component", None) == COMPANION_COMPID)

    def _companion_request(self, m) -> None:
        """MAV_CMD_USER_1 / PARAM_SET SKW_ENGAGE to the companion: acknowledged, queued (1 engage, 0 disengage)."""
        src = (m.get_srcSystem(), m.get_srcComponent())
        if m.get_type() == "COMMAND_LONG":
            if m.command != mavlink.MAV_CMD_USER_1:
                self._send(self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0, *src))
                return
            ok = m.param1 in (0.0, 1.0)
            if ok:
                self.companion_requests.append(CompanionRequest(self.clock_s, "command", m.param1 == 1.0, *src))
            self._send(self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_ACCEPTED if ok
                                                   else mavlink.MAV_RESULT_DENIED, 0, 0, *src))
            return
        pid = m.param_id.decode() if isinstance(m.param_id, bytes) else str(m.param_id)
        pid = pid.rstrip("\x00")
        if pid != ENGAGE_PARAM or m.param_value not in (0.0, 1.0):
            return                                  # not ours / not a valid value: no PARAM_VALUE (refused)
        self.companion_requests.append(CompanionRequest(self.clock_s, "parameter", m.param_value == 1.0, *src))
        self._send(self.mav.param_value_encode(ENGAGE_PARAM.encode(), float(m.param_value),
                                               mavlink.MAV_PARAM_TYPE_INT8, 1, 0))

    def pop_companion_requests(self) -> list[CompanionRequest]:
        """Engage / disengage requests received since the last call (oldest first)."""
        out, self.companion_requests = self.companion_requests, []
        return out

    # ------------------------------------------------------------ streams (issue 12)
    def _rate_clock(self) -> float:
        return self.sim_time_s if self.coord is not None else self.monotonic()

    def rx_rates_hz(self) -> dict[str, float]:
        """Measured rate per received message type over the last ``rate_window_s`` (Hz)."""
        return self.rates.rates_hz(self._rate_clock())

    def request_streams(self, rates_hz: dict[str, float], *, timeout_s: float = 0.5) -> dict[str, str]:
        """Ask for each message at its rate: MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2
        interval us), and where that is not ACCEPTED within ``timeout_s`` (2 tries), REQUEST_DATA_STREAM
        of its group (:data:`companion.streams.DATA_STREAM_OF`). Blocking, bounded: at most
        ``2 * timeout_s`` per message. Returns message -> ``"interval"`` / ``"data_stream"`` / ``"refused"``
        for this call (:attr:`stream_method` / :attr:`streams_requested` keep every request so far)."""
        out: dict[str, str] = {}
        for name, hz in rates_hz.items():
            iv = message_interval_us(hz)
            msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            ack = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msgid), float(iv), timeout_s=timeout_s,
                               retries=2)
            if ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED:
                how = "interval"
            elif name in DATA_STREAM_OF:
                self._send(self.mav.request_data_stream_encode(self.target_system, AUTOPILOT_COMPID,
                                                               DATA_STREAM_OF[name], max(1, int(round(hz))), 1))
                how = "data_stream"
            else:
                how = "refused"
                log.warning("autopilot %d: stream %s (%g Hz) refused and has no REQUEST_DATA_STREAM group",
                            self.target_system, name, hz)
            self.streams_requested[name] = float(hz)
            self.stream_method[name] = out[name] = how
        return out

    def verify_streams(self, rates_hz: dict[str, float] | None = None) -> list[StreamShortfall]:
        """Streams measured below 80 % of the rate asked (default: those of :meth:`request_streams`),
        each logged as a warning."""
        wanted = self.streams_requested if rates_hz is None else rates_hz
        short = stream_shortfalls(self.rx_rates_hz(), wanted)
        for s in short:
            log.warning("autopilot %d: stream rate not met: %s", self.target_system, s)
        return short

    def request_origins(self) -> None:
        """Ask (no waiting) for GPS_GLOBAL_ORIGIN (the EKF origin) and HOME_POSITION (MAV_CMD_REQUEST_MESSAGE)."""
        for msgid in (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink.MAVLINK_MSG_ID_HOME_POSITION):
            self._send(self.mav.command_long_encode(self.target_system, AUTOPILOT_COMPID,
                                                    mavlink.MAV_CMD_REQUEST_MESSAGE, 0, float(msgid), 0, 0, 0, 0, 0,
                                                    0))

    def keepalive(self) -> bool:
        """Our HEARTBEAT if ``HEARTBEAT_PERIOD_S`` passed since the last (link clock in lockstep, else
        monotonic); True if one was sent. :meth:`drain` calls it when ``auto_heartbeat``."""
        now = self._rate_clock()
        if now < self._hb_next_s:
            return False
        self.heartbeat()
        return True

