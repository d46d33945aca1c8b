"""The MAVLink surface of the SITL autopilot: decoding, mode machine, commands,
parameters, guided setpoints and stream scheduling, without sockets or physics.

:class:`AutopilotSurface` is a pure decision core: the process feeds it decoded
messages (:meth:`AutopilotSurface.handle`) and the vehicle state every physics
step (:meth:`AutopilotSurface.tick`), and sends the messages these return; it
asks :meth:`AutopilotSurface.nav_target` what the inner loops should fly.
Simulated time is an integer count of microseconds since boot (``now_us``), so
lockstep runs are deterministic.

It mimics ArduPlane where a ground station can tell (HEARTBEAT type/autopilot,
custom modes, base_mode flags, COMMAND_ACK results, parameter protocol), see the
docs/autopilot.md. Deviations: after the guided timeout
the mode becomes LOITER (ArduPlane stays in GUIDED and loiters about the guided
point) so that the fallback shows in the heartbeat.

Issue 12 (docs/sitl-autopilot.md): stream rates per link (:mod:`sitl.link_rates`; the process
passes the sender as ``link``), missions and AUTO (:mod:`sitl.waypoints`), guided points
(DO_REPOSITION, guided mission items, SET_POSITION_TARGET_GLOBAL_INT), the in-flight disarm
check (force 21196), an EKF origin apart from the mission origin, and the ``px4`` dialect
(:mod:`sitl.dialects`: PX4's documented offboard rules emulated, not PX4).

Malformed input never raises out of this module: :class:`FrameDecoder` splits a
UDP datagram into frames and counts bad ones; handlers count and drop wrong
target systems, NaN / out-of-range setpoints and unknown commands.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion import frames  # noqa: E402
from sitl.params import STREAM_RATE_PARAMS, ParamRejected, ParamSpec, ParamTable  # noqa: E402
from sitl import dialects, waypoints  # noqa: E402
from sitl.link_rates import LinkRates  # noqa: E402
from sitl.sim_state import sim_state_message  # noqa: E402
from companion.signing import FrameSigner, SignatureGate  # noqa: E402

# --------------------------------------------------------------------------- modes
#: ArduPlane custom_mode numbers (ArduPlane's Mode::Number).
MODE_MANUAL: int = 0
MODE_CIRCLE: int = 1
MODE_STABILIZE: int = 2
MODE_FBWA: int = 5
MODE_AUTO: int = 10
MODE_RTL: int = 11
MODE_LOITER: int = 12
MODE_GUIDED: int = 15

#: Modes this autopilot flies: custom_mode -> name (the names MAVProxy uses).
SUPPORTED_MODES: dict[int, str] = {
    MODE_MANUAL: "MANUAL",
    MODE_FBWA: "FBWA",
    MODE_RTL: "RTL",
    MODE_LOITER: "LOITER",
    MODE_GUIDED: "GUIDED",
    MODE_AUTO: "AUTO",
}
MODE_BY_NAME: dict[str, int] = {v: k for k, v in SUPPORTED_MODES.items()}

#: Autopilot component id (MAV_COMP_ID_AUTOPILOT1).
AUTOPILOT_COMPID: int = 1

#: SET_ATTITUDE_TARGET type_mask bits (ignore flags).
ATT_IGNORE_BODY_ROLL_RATE: int = 1
ATT_IGNORE_BODY_PITCH_RATE: int = 2
ATT_IGNORE_BODY_YAW_RATE: int = 4
ATT_IGNORE_THRUST: int = 64
ATT_IGNORE_ATTITUDE: int = 128

#: Quaternion norms accepted (then normalised); others are refused as malformed.
QUAT_NORM_TOLERANCE: float = 0.1

#: Counters exposed by NAMED_VALUE_INT (names <= 10 chars) and stats().
COUNTER_NAMES: tuple[str, ...] = (
    "rx_msgs",      # valid MAVLink messages decoded
    "bad_frames",   # CRC / length / flag errors, garbage bytes
    "trunc",        # datagrams ending in a truncated frame
    "bad_dgram",    # datagrams that held no valid frame
    "wrong_tgt",    # messages addressed to another system/component
    "bad_setpt",    # setpoints refused: NaN/inf, bad quaternion, thrust outside [0, 1]
    "clamp_setp",   # setpoints accepted but clamped to the roll/pitch limits
    "ign_mode",     # setpoints received outside GUIDED (ignored, like ArduPlane)
    "setpoints",    # setpoints accepted
    "unsup_cmd",    # commands answered MAV_RESULT_UNSUPPORTED
    "bad_cmd",      # commands refused (DENIED/FAILED) for bad parameters
    "param_rej",    # PARAM_SET refused
    "unhandled",    # valid messages this autopilot does not act on
    "handler_ex",   # exceptions caught in handlers (should stay 0)
    "ls_bad",       # malformed lockstep datagrams
    "guid_tmo",     # guided setpoint timeouts (fallbacks to LOITER)
    "mis_rej",      # mission uploads refused or cancelled
    "ofb_rej",      # px4 dialect: switches to OFFBOARD refused (no setpoint stream > 2 Hz)
    "ofb_loss",     # px4 dialect: OFFBOARD setpoint losses (COM_OF_LOSS_T fallbacks)
    "arm_rej",      # disarm refused while flying (not forced with 21196)
)

#: Signing counters (only when a signing key is configured; stats() and the process stats).
SIGNING_COUNTER_NAMES: tuple[str, ...] = (
    "sig_ok",       # correctly signed messages accepted
    "sig_bad",      # signed with a wrong key / bad signature: rejected
    "sig_replay",   # correct signature but old timestamp (replay) or stale new stream: rejected
    "unsig_rej",    # unsigned messages of a state-changing type: rejected
    "unsig_ok",     # unsigned messages accepted by UNSIGNED_ALLOWED (read-only)
)

#: Message types accepted UNSIGNED when signing is on (docs/security.md, "MAVLink 2 signing"): only
#: messages that change no vehicle state and no stream a companion relies on. Everything
#: else (SET_ATTITUDE_TARGET, COMMAND_LONG/INT, SET_MODE, PARAM_SET, REQUEST_DATA_STREAM,
#: SET_MESSAGE_INTERVAL via COMMAND_*, MISSION_*, FILE_TRANSFER_PROTOCOL, unknown types)
#: must be correctly signed.
UNSIGNED_ALLOWED: frozenset[str] = frozenset({
    "HEARTBEAT", "SYSTEM_TIME", "TIMESYNC", "RADIO_STATUS",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "AUTOPILOT_VERSION_REQUEST", "MISSION_REQUEST_LIST",
})

# Sensor bits reported present/enabled/healthy in SYS_STATUS.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | mavlink.MAV_SYS_STATUS_AHRS)
#: Health-only bits: no geofence, reported healthy (a GCS reads "not healthy" as a breach).
_HEALTH_ONLY = mavlink.MAV_SYS_STATUS_GEOFENCE

#: REQUEST_DATA_STREAM groups (ArduPilot's SRn_* groups) -> messages.
DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("GPS_RAW_INT",),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE", "MISSION_CURRENT"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME",),
}

#: MAVLink FTP (not offered; requests are NAKed): header length and codes.
FTP_HEADER_LEN: int = 12
FTP_OP_NAK: int = 129
FTP_OP_OPEN_FILE_RO: int = 4
FTP_ERR_UNKNOWN_COMMAND: int = 7
FTP_ERR_FILE_NOT_FOUND: int = 10

#: Firmware version reported in AUTOPILOT_VERSION: 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL.
FLIGHT_SW_VERSION: int = (0 << 24) | (1 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL

#: Fixed epoch for SYSTEM_TIME in lockstep (2026-01-01T00:00:00Z), microseconds.
DEFAULT_EPOCH_US: int = 1_767_225_600_000_000

#: ArduPlane's "force" value of COMPONENT_ARM_DISARM param2 (skips the in-flight disarm check).
ARM_FORCE_MAGIC: float = 21196.0
#: The aircraft counts as flying (disarm refused unless forced) above this airspeed (m/s)
#: and this height above home (m); ArduPlane's is_flying() uses airspeed and ground speed.
FLYING_AIRSPEED_MPS: float = 8.0
FLYING_HEIGHT_M: float = 5.0
#: PX4 dialect parameters (PX4's names, defaults and ranges).
PX4_PARAMS: tuple = (
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "px4: OFFBOARD setpoint loss timeout"),
    ParamSpec("COM_OBL_RC_ACT", 0.0, 0.0, 7.0, "", "px4: action after offboard loss: 0 Position, "
              "2 Manual, 3 Return, 5 Hold (others: Hold)"),
)


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class VehicleState:
    """What the autopilot's "sensors" report; all SI, ENU local frame about the origin.

    ``yaw_rad`` is the NED heading (0 north, clockwise), ``roll_rad``/``pitch_rad``
    the NED body Euler angles; ``*speed_rps`` body rates p, q, r in rad/s;
    ``throttle`` in [0, 1]; ``beta_rad`` sideslip. It also satisfies
    :class:`sitl.control.AttitudeSource` (``body_rates_rps``), so that one record
    per physics step serves the inner loops and the MAVLink surface.
    """

    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rps: float = 0.0
    pitchspeed_rps: float = 0.0
    yawspeed_rps: float = 0.0
    airspeed_mps: float = 0.0
    throttle: float = 0.0
    beta_rad: float = 0.0

    @property
    def body_rates_rps(self) -> tuple[float, float, float]:
        return (self.rollspeed_rps, self.pitchspeed_rps, self.yawspeed_rps)


_new_object = object.__new__


def fast_vehicle_state(position_enu_m: np.ndarray, velocity_enu_mps: np.ndarray, roll_rad: float,
                       pitch_rad: float, yaw_rad: float, rollspeed_rps: float, pitchspeed_rps: float,
                       yawspeed_rps: float, airspeed_mps: float, throttle: float, beta_rad: float) -> VehicleState:
    """``VehicleState(...)`` with every field given, equal to it (same fields, ``==``, ``repr``), for
    the SITL's per-step record: the frozen dataclass's ``__init__`` sets each field through
    ``object.__setattr__`` (measured 12.9 us a record on this machine; this: 3.6 us, issue 16).
    No validation either way (the dataclass has none)."""
    st = _new_object(VehicleState)
    st.__dict__.update({"position_enu_m": position_enu_m, "velocity_enu_mps": velocity_enu_mps,
                        "roll_rad": roll_rad, "pitch_rad": pitch_rad, "yaw_rad": yaw_rad,
                        "rollspeed_rps": rollspeed_rps, "pitchspeed_rps": pitchspeed_rps,
                        "yawspeed_rps": yawspeed_rps, "airspeed_mps": airspeed_mps, "throttle": throttle,
                        "beta_rad": beta_rad})
    return st


@dataclass(frozen=True)
class NavTarget:
    """What the inner loops should fly this step (output of the mode machine).

    ``kind``:
      * ``"manual"``   - surfaces neutral, throttle ``throttle`` (MANUAL; no RC in SITL)
      * ``"attitude"`` - hold ``roll_rad``, ``pitch_rad``, ``throttle`` (GUIDED setpoint)
      * ``"level"``    - wings level, hold ``alt_m`` and ``airspeed_mps`` (FBWA without sticks)
      * ``"loiter"``   - circle ``center_enu_m`` (x, y), radius ``radius_m``, at ``alt_m``
        (ENU z, m) and ``airspeed_mps`` (LOITER, RTL, GUIDED without setpoint or about a
        guided point, AUTO loiter items)
      * ``"waypoint"`` - follow the leg ``track_from_enu_m -> center_enu_m`` (L1,
        :mod:`sitl.l1_guidance`) at ``alt_m`` and ``airspeed_mps`` (AUTO)
    ``armed`` False means throttle is forced to 0 (the inner loops still fly).
    """

    kind: str
    armed: bool
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    throttle: float = 0.0
    center_enu_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0
    alt_m: float = 0.0
    airspeed_mps: float = 0.0
    #: ``"waypoint"`` only: start (E, N m) of the leg that ends at ``center_enu_m`` (L1 guidance)
    track_from_enu_m: tuple[float, float] = (0.0, 0.0)


@dataclass
class GuidedSetpoint:
    roll_rad: float
    pitch_rad: float
    throttle: float
    time_us: int


# --------------------------------------------------------------------------- helpers
def quaternion_to_roll_pitch(q: tuple[float, float, float, float]) -> tuple[float, float]:
    """Roll and pitch (rad) of a unit quaternion ``(w, x, y, z)`` (NED body, ZYX Euler)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return roll, math.asin(s)


def roll_pitch_yaw_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> list[float]:
    """``[w, x, y, z]`` of NED body ZYX Euler angles (for clients and tests)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def _text(value) -> str:
    if isinstance(value, (bytes, bytearray)):
        return value.split(b"\x00", 1)[0].decode("ascii", "replace")
    return str(value).split("\x00", 1)[0]


def _next_marker(data: bytes, start: int, n: int) -> int:
    """Index of the first MAVLink v1 / v2 start marker at or after ``start`` (``n`` if none); C-speed
    ``find`` instead of a Python byte loop (60 kB of fuzz garbage)."""
    a = data.find(mavlink.PROTOCOL_MARKER_V2, start)
    b = data.find(mavlink.PROTOCOL_MARKER_V1, start)
    a, b = (n if a < 0 else a), (n if b < 0 else b)
    return min(a, b)


class FrameDecoder:
    """Split one UDP datagram into MAVLink v1/v2 frames and decode them.

    Each datagram is parsed on its own (a truncated frame never leaks into the
    next datagram). Garbage, bad CRC, bad length and unknown incompat flags are
    counted in ``counters`` and dropped; never raises.

    With a ``gate`` (:class:`companion.signing.SignatureGate`), a decoded message passes
    only if correctly signed, or unsigned and of a type in ``unsigned_allowed``; the
    others are dropped and counted in ``sig_counters`` (not in ``rx_msgs``). A frame
    with a bad signature is rejected whatever its type.
    """

    def __init__(self, counters: dict[str, int], gate=None,
                 unsigned_allowed: frozenset[str] = UNSIGNED_ALLOWED) -> None:
        self.counters = counters
        self._mav = mavlink.MAVLink(None)
        self.gate = gate
        self.unsigned_allowed = frozenset(unsigned_allowed)
        self.sig_counters: dict[str, int] = {k: 0 for k in SIGNING_COUNTER_NAMES}

    def _admit(self, frame: bytearray, msg) -> bool:
        """Signing policy for one decoded frame (only called with a gate)."""
        signed = frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
        if signed:
            verdict = self.gate.check(bytes(frame), msg.get_srcSystem(), msg.get_srcComponent())
            key = {"ok": "sig_ok", "bad": "sig_bad"}.get(verdict, "sig_replay")
            self.sig_counters[key] += 1
            return verdict == "ok"
        if msg.get_type() in self.unsigned_allowed:
            self.sig_counters["unsig_ok"] += 1
            return True
        self.sig_counters["unsig_rej"] += 1
        return False

    def decode_datagram(self, data: bytes) -> list:
        out = []
        i, n = 0, len(data)
        bad = False
        while i < n:
            magic = data[i]
            if magic == mavlink.PROTOCOL_MARKER_V2:
                if n - i < 3:
                    self.counters["trunc"] += 1
                    bad = True
                    break
                length = data[i + 1] + mavlink.HEADER_LEN_V2 + 2
                if data[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED:
                    length += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
            elif magic == mavlink.PROTOCOL_MARKER_V1:
                if n - i < 2:
                    self.counters["trunc"] += 1
                    bad = True
                    break
                length = data[i + 1] + mavlink.HEADER_LEN_V1 + 2
            else:
                # garbage: skip to the next possible start marker
                j = _next_marker(data, i + 1, n)
                self.counters["bad_frames"] += 1
                bad = True
                i = j
                continue
            if i + length > n:
                self.counters["trunc"] += 1
                bad = True
                break
            frame = bytearray(data[i:i + length])
            try:
                if magic == mavlink.PROTOCOL_MARKER_V2 and (frame[2] & ~mavlink.MAVLINK_IFLAG_SIGNED):
                    raise mavlink.MAVError("unknown incompat flags")
                msg = self._mav.decode(frame)
            except Exception:  # MAVError, struct errors, anything: count and resync
                self.counters["bad_frames"] += 1
                bad = True
                i += 1
                continue
            i += length
            if isinstance(msg, mavlink.MAVLink_unknown):
                if self.gate is not None and not self._admit(frame, msg):
                    continue
                self.counters["unhandled"] += 1
                continue
            if self.gate is not None and not self._admit(frame, msg):
                continue
            out.append(msg)
        if not out and (bad or n == 0):
            self.counters["bad_dgram"] += 1
        self.counters["rx_msgs"] += len(out)
        return out


class StreamScheduler:
    """Per-message intervals in simulated microseconds; which messages are due now."""

    def __init__(self) -> None:
        self.interval_us: dict[str, int] = {}
        self.next_us: dict[str, int] = {}
        self._earliest_us = 0  # no stream is due before this (skips the loop on most steps)

    def set_rate_hz(self, name: str, rate_hz: float, now_us: int = 0) -> None:
        if rate_hz <= 0 or not math.isfinite(rate_hz):
            self.interval_us.pop(name, None)
            self.next_us.pop(name, None)
            self._earliest_us = min(self.next_us.values(), default=0)
            return
        self.set_interval_us(name, int(round(1e6 / rate_hz)), now_us)

    def set_interval_us(self, name: str, interval_us: int, now_us: int = 0) -> None:
        if interval_us <= 0:
            self.set_rate_hz(name, 0.0)
            return
        self.interval_us[name] = int(interval_us)
        self.next_us[name] = int(now_us)
        self._earliest_us = min(self.next_us.values())

    def due(self, now_us: int) -> list[str]:
        if now_us < self._earliest_us:
            return []
        out = []
        for name, t in self.next_us.items():
            if now_us >= t:
                out.append(name)
                nxt = t + self.interval_us[name]
                self.next_us[name] = nxt if nxt > now_us else now_us + self.interval_us[name]
        self._earliest_us = min(self.next_us.values(), default=0)
        return out


# --------------------------------------------------------------------------- core
@dataclass
class SurfaceConfig:
    sysid: int = 1
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 0.0
    armed: bool = False
    initial_mode: int = MODE_FBWA
    #: manual / trim throttle used where a mode has no throttle of its own (MANUAL)
    trim_throttle: float = 0.5
    #: SYSTEM_TIME unix time source (microseconds); default fixed epoch + sim time
    unix_time_us: Callable[[int], int] | None = None
    #: MAVLink 2 signing key (32 bytes); None: no signing (everything accepted, nothing signed)
    signing_key: bytes | None = None
    #: initial signing timestamp, 10 us ticks since 2015 (the process passes the wall clock)
    signing_timestamp: int = 0
    #: this autopilot's EKF origin (lat deg, lon deg, alt m AMSL): LOCAL_POSITION_NED, HOME_POSITION
    #: x/y/z and GPS_GLOBAL_ORIGIN refer to it; None: the mission origin (origin_*)
    ekf_origin: tuple[float, float, float] | None = None
    #: "ardupilot" (ArduPlane) or "px4" (PX4's documented offboard rules emulated, sitl.dialects)
    dialect: str = "ardupilot"


class AutopilotSurface:
    """ArduPlane-like MAVLink behaviour of one simulated UAV (pure; see module doc)."""

    def __init__(self, config: SurfaceConfig | None = None, params: ParamTable | None = None) -> None:
        self.config = cfg = config or SurfaceConfig()
        if cfg.initial_mode not in SUPPORTED_MODES:
            raise ValueError(f"initial_mode {cfg.initial_mode} not one of {SUPPORTED_MODES}")
        self.params = params or ParamTable()
        self.params.force("SYSID_THISMAV", cfg.sysid)
        self.params.force("HOME_LAT", cfg.origin_lat_deg)
        self.params.force("HOME_LON", cfg.origin_lon_deg)
        self.params.force("HOME_ALT", cfg.origin_alt_m)
        if cfg.dialect not in dialects.DIALECTS:
            raise ValueError(f"dialect must be one of {sorted(dialects.DIALECTS)}, got {cfg.dialect!r}")
        self.dialect = dialects.DIALECTS[cfg.dialect]
        self._px4 = self.dialect is dialects.PX4
        if self.dialect is dialects.PX4:
            for spec in PX4_PARAMS:
                if spec.name not in self.params:
                    self.params.add(spec)
        #: PX4 offboard control signal (setpoint arrival times; px4 dialect only)
        self.offboard = dialects.OffboardSignal()
        org = (cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_alt_m)
        self.ekf_origin = tuple(float(v) for v in cfg.ekf_origin) if cfg.ekf_origin is not None else org
        self._ekf_is_origin = self.ekf_origin == org
        self.sysid = int(cfg.sysid)
        self.counters: dict[str, int] = {k: 0 for k in COUNTER_NAMES}
        #: valid messages without a handler, by type; unsupported commands, by id (diagnostics)
        self.unhandled_types: dict[str, int] = {}
        self.unsupported_commands: dict[int, int] = {}
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=AUTOPILOT_COMPID)
        gate = None
        if cfg.signing_key is not None:
            gate = SignatureGate(cfg.signing_key, cfg.signing_timestamp)
            # sign our own stream (pymavlink signs in pack(); link id 0)
            self.mav.signing.secret_key = gate.key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int(cfg.signing_timestamp)
        self.signing_gate = gate
        #: packs one outgoing message (signed when signing is on; :class:`companion.signing.FrameSigner`)
        self.pack = (FrameSigner(gate.key).pack if gate is not None
                     else lambda msg, mav: msg.pack(mav))
        self.decoder = FrameDecoder(self.counters, gate)
        self.armed = bool(cfg.armed)
        self.mode = cfg.initial_mode
        self.setpoint: GuidedSetpoint | None = None
        self.mode_log: list[tuple[float, str, str]] = []
        #: issue 12: every mode request received, (sim time s, "sysid/compid" of the sender)
        self.mode_requests: list[tuple[float, str]] = []
        #: issue 12: frames to forward to the other links (MAVLink routing; autopilot.py sends them)
        self.routed: list[bytes] = []
        self.loiter_center: tuple[float, float] | None = None
        self.hold_alt_m: float | None = None
        #: (x, y, z) ENU of home in the local frame (the origin unless DO_SET_HOME)
        self.home_enu_m = (0.0, 0.0, 0.0)
        self.home_geo = (cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_alt_m)
        #: the default link's scheduler (--out addresses, callers naming no link)
        self.streams = StreamScheduler()
        #: per-link rate tables (sitl.link_rates); the link of the message being handled
        self.links = LinkRates(self.streams)
        self._link = None
        #: message name -> interval override from SET_MESSAGE_INTERVAL (-1 off); absent: param rate
        self.interval_override_us: dict[str, int] = self.links.default_overrides
        #: missions (sitl.waypoints): protocol + AUTO sequencer; GUIDED position target (ENU m)
        self.mission = waypoints.MissionProtocol(self.mav, self.counters)
        self.auto = waypoints.AutoSequencer(self.mission, self._item_enu)
        self.guided_target_enu: tuple[float, float, float] | None = None
        self._outbox: list = []
        self._param_version = 0
        self._guid_timeout_s: float | None = None   # guided_timeout_us's cache (value it was made from)
        self._guid_timeout_us = 0
        self._geo_memo: tuple | None = None
        self._nav_key: tuple | None = None
        self._nav_cached: NavTarget | None = None
        self._last_state: VehicleState | None = None
        #: issue 15: the true state for SIM_STATE (the process sets it when the reported state is an estimate)
        self.truth_source: Callable[[], VehicleState] | None = None
        self.now_us = 0
        self._builders: dict[str, Callable[[VehicleState, int], object]] = {
            "HEARTBEAT": self._heartbeat,
            "SYS_STATUS": self._sys_status,
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position,
            "GLOBAL_POSITION_INT": self._global_position,
            "VFR_HUD": self._vfr_hud,
            "SYSTEM_TIME": self._system_time,
            "GPS_RAW_INT": self._gps_raw,
            "SIM_STATE": self._sim_state,
            "EXTENDED_SYS_STATE": self._ext_state,
            "HOME_POSITION": self._home_position,
            "AUTOPILOT_VERSION": self._autopilot_version,
            "NAMED_VALUE_INT": self._stats_messages,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin,
            "MISSION_CURRENT": self._mission_current,
        }
        for pname in STREAM_RATE_PARAMS:
            self._apply_stream_param(pname)
        self.params.on_change(self._on_param)
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Skyweave SITL sysid {self.sysid} "
                        f"{self._mode_name(self.mode)}")
        if self.dialect is dialects.PX4:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "PX4 offboard rules emulated (not PX4)")

    # ------------------------------------------------------------------ params
    def _apply_stream_param(self, pname: str) -> None:
        name = STREAM_RATE_PARAMS[pname]
        if name in self.links.overrides(self._link):
            return
        self.links.scheduler(self._link).set_rate_hz(name, self.params.get(pname), self.now_us)

    def _on_param(self, name: str, value: float) -> None:
        """A parameter changed; an SR_* change applies to the link that sent it only
        (the default link when the change came from no link: start-up, in-process)."""
        self._param_version += 1
        if name in STREAM_RATE_PARAMS:
            self.links.overrides(self._link).pop(STREAM_RATE_PARAMS[name], None)
            self._apply_stream_param(name)

    @property
    def guided_timeout_us(self) -> int:
        """GUID_TIMEOUT in us (asked every physics step in GUIDED: converted once per value, issue 16)."""
        v = self.params.get("GUID_TIMEOUT")
        if v != self._guid_timeout_s:
            self._guid_timeout_s, self._guid_timeout_us = v, int(round(v * 1e6))
        return self._guid_timeout_us

    # ------------------------------------------------------------------ output
    def statustext(self, severity: int, text: str) -> None:
        self._outbox.append(self.mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))

    def _take_outbox(self) -> list:
        out, self._outbox = self._outbox, []
        return out

    def stats(self) -> dict[str, int]:
        """The input counters (see :data:`COUNTER_NAMES`), plus :data:`SIGNING_COUNTER_NAMES`
        when signing is configured."""
        out = dict(self.counters)
        if self.signing_gate is not None:
            out.update(self.decoder.sig_counters)
        return out

    # ------------------------------------------------------------------ mode machine
    def _mode_name(self, mode: int) -> str:
        return self.dialect.mode_name(mode, SUPPORTED_MODES.get(mode, str(mode)))

    def set_mode(self, mode: int, state: VehicleState | None, reason: str = "") -> bool:
        """Change mode (False: not flown here, or AUTO without a mission, as ArduPlane refuses)."""
        if mode not in SUPPORTED_MODES:
            return False
        st = state or self._last_state
        if mode == MODE_AUTO:
            if not self.mission.has_mission() or st is None:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "AUTO refused: no mission")
                return False
            self.auto.start(st.position_enu_m)
        self.mode = mode
        if st is not None:
            self.loiter_center = (float(st.position_enu_m[0]), float(st.position_enu_m[1]))
            self.hold_alt_m = float(st.position_enu_m[2])
        if mode == MODE_GUIDED:
            self.setpoint = None
            self.guided_target_enu = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mode {self._mode_name(mode)}{reason}")
        #: (sim time s, mode name, reason) of every mode change (the stats; issue 8 failsafe checks)
        self.mode_log.append((self.now_us / 1e6, SUPPORTED_MODES[mode], reason.strip(" ()")))
        return True

    def nav_target(self, state: VehicleState) -> NavTarget:
        """What the inner loops fly now (call after :meth:`tick`).

        The record is cached and rebuilt only when an input changed (mode, arming,
        setpoint, loiter point, a parameter): it is asked for every physics step.
        """
        # the setpoint itself (compared by value), not id(): two setpoints handled between two steps
        # let the first one's freed address be reused by the third, and id() then matched a stale key
        # (a nondeterministic stale attitude; found with duplicated / delayed frames, issue 8)
        key = (self.mode, self.armed, self.setpoint, self.loiter_center, self.hold_alt_m,
               self.home_enu_m, self._param_version, self.guided_target_enu, self.auto.leg)
        if key == self._nav_key and self.loiter_center is not None:
            return self._nav_cached
        t = self._nav_target(state)
        self._nav_key = (self.mode, self.armed, self.setpoint, self.loiter_center, self.hold_alt_m,
                         self.home_enu_m, self._param_version, self.guided_target_enu, self.auto.leg)
        self._nav_cached = t
        return t

    def _nav_target(self, state: VehicleState) -> NavTarget:
        p = self.params
        cruise = p.get("AIRSPEED_CRUISE")
        radius = p.get("WP_LOITER_RAD")
        if self.loiter_center is None or self.hold_alt_m is None:
            self.loiter_center = (float(state.position_enu_m[0]), float(state.position_enu_m[1]))
            self.hold_alt_m = float(state.position_enu_m[2])
        if self.mode == MODE_MANUAL:
            return NavTarget("manual", self.armed, throttle=self.config.trim_throttle)
        if self.mode == MODE_FBWA:
            return NavTarget("level", self.armed, alt_m=self.hold_alt_m, airspeed_mps=cruise)
        if self.mode == MODE_RTL:
            return NavTarget("loiter", self.armed, center_enu_m=(self.home_enu_m[0], self.home_enu_m[1]),
                             radius_m=radius, alt_m=self.home_enu_m[2] + p.get("RTL_ALTITUDE"),
                             airspeed_mps=cruise)
        if self.mode == MODE_GUIDED and self.setpoint is not None:
            sp = self.setpoint
            return NavTarget("attitude", self.armed, roll_rad=sp.roll_rad, pitch_rad=sp.pitch_rad,
                             throttle=sp.throttle)
        if self.mode == MODE_GUIDED and self.guided_target_enu is not None:
            # ArduPlane flies to a guided point and loiters about it (DO_REPOSITION, guided items)
            g = self.guided_target_enu
            return NavTarget("loiter", self.armed, center_enu_m=(g[0], g[1]), radius_m=radius, alt_m=g[2],
                             airspeed_mps=cruise)
        if self.mode == MODE_AUTO and self.auto.leg is not None:
            leg = self.auto.leg
            if leg.command == waypoints.NAV_LOITER_UNLIM:
                return NavTarget("loiter", self.armed, center_enu_m=leg.to_enu_m[:2], radius_m=radius,
                                 alt_m=leg.to_enu_m[2], airspeed_mps=cruise)
            return NavTarget("waypoint", self.armed, center_enu_m=leg.to_enu_m[:2], alt_m=leg.to_enu_m[2],
                             airspeed_mps=cruise, track_from_enu_m=leg.from_en_m)
        # LOITER, and GUIDED before its first setpoint (ArduPlane loiters there too)
        return NavTarget("loiter", self.armed, center_enu_m=self.loiter_center, radius_m=radius,
                         alt_m=self.hold_alt_m, airspeed_mps=cruise)

    def observe(self, state: VehicleState) -> None:
        """Record the vehicle state without advancing time (process start-up)."""
        self._last_state = state

    # ------------------------------------------------------------------ tick
    def tick(self, now_us: int, state: VehicleState) -> list:
        """Advance to ``now_us``: guided timeout, due streams, queued STATUSTEXT."""
        common, per_link = self.tick_links(now_us, state)
        return common + per_link[None] if None in per_link else common

    def tick_links(self, now_us: int, state: VehicleState) -> tuple[list, dict]:
        """Like :meth:`tick`, with the streams per link: ``(to_everyone, {link: streams})``;
        link ``None`` is the default link (``--out`` addresses, peers without a table)."""
        self.now_us = int(now_us)
        self._last_state = state
        self._link = None
        if self.mode == MODE_GUIDED and self._px4:
            self._px4_offboard_loss(state)
        elif (self.mode == MODE_GUIDED and self.setpoint is not None
                and self.now_us - self.setpoint.time_us >= self.guided_timeout_us):
            self.counters["guid_tmo"] += 1
            self.set_mode(MODE_LOITER, state, reason=f" (GUIDED setpoint timeout "
                          f"{self.params.get('GUID_TIMEOUT'):g}s t={self.now_us / 1e6:.3f})")
        if self.mode == MODE_AUTO:
            self._auto_step(state)
        if self.mission.upload is not None:
            self._outbox.extend(self.mission.tick(self.now_us))
        out = self._take_outbox() if self._outbox else []
        due = self.links.due(self.now_us)
        if not due:
            return out, {}
        built: dict[str, list] = {}
        per_link: dict = {}
        for link, names in due.items():
            msgs = per_link[link] = []
            for name in names:
                m = built.get(name)
                if m is None:
                    b = self._builders[name](state, self.now_us)
                    m = built[name] = b if isinstance(b, list) else [b]
                msgs.extend(m)
        return out, per_link

    def _auto_step(self, state: VehicleState) -> None:
        """AUTO: waypoint reached -> MISSION_ITEM_REACHED; RTL items and mission end -> RTL."""
        for kind, seq in self.auto.update(state.position_enu_m, self.params.get("WP_RADIUS")):
            if kind == "reached":
                self._outbox.append(self.mav.mission_item_reached_encode(seq))
                self.statustext(mavlink.MAV_SEVERITY_INFO, f"Reached waypoint #{seq}")
            elif kind == "rtl":
                self.set_mode(MODE_RTL, state, reason=" (mission RTL)")
            elif kind == "complete":
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Mission complete, changing mode to RTL")
                self.set_mode(MODE_RTL, state, reason=" (mission end)")

    def _px4_offboard_loss(self, state: VehicleState) -> None:
        """px4: in OFFBOARD, no setpoint for COM_OF_LOSS_T -> the COM_OBL_RC_ACT action."""
        tmo_us = int(round(self.params.get("COM_OF_LOSS_T") * 1e6))
        if not self.offboard.lost(self.now_us, tmo_us):
            return
        act = int(self.params.get("COM_OBL_RC_ACT"))
        target = dialects.PX4_LOSS_ACTIONS.get(act)
        note = "" if target is not None else f" (action {act} not emulated: Hold)"
        self.counters["ofb_loss"] += 1
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Offboard signal lost{note}"[:50])
        self.set_mode(target if target is not None else MODE_LOITER, state,
                      reason=f" (offboard loss {self.params.get('COM_OF_LOSS_T'):g}s t={self.now_us / 1e6:.3f})")

    # ------------------------------------------------------------------ input
    def handle_datagram(self, data: bytes, now_us: int, link=None) -> list:
        """Decode one UDP datagram and handle every message in it (never raises).

        ``link`` names the sender (the process passes its UDP address): stream-rate requests
        in the datagram change that link's rates only (:mod:`sitl.link_rates`).
        """
        out = []
        msgs = self.decoder.decode_datagram(data)
        if msgs and link is not None:
            self.links.touch(link)
        for msg in msgs:
            self._link = link
            try:
                out.extend(self.handle(msg, now_us))
            finally:
                self._link = None
            if self._routed_elsewhere(msg):
                self.routed.append(bytes(msg.get_msgbuf()))
        if self.signing_gate is not None:  # we send with at least the newest timestamp accepted
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, self.signing_gate.timestamp)
        return out

    def _routed_elsewhere(self, msg) -> bool:
        """Issue 12, ArduPilot's MAVLink routing (minimal): a message for another system or another
        component (a GCS's MAV_CMD_USER_1 to the companion, the companion's COMMAND_ACK to the GCS),
        and HEARTBEAT / STATUSTEXT of the other components (companion, gimbal), go to the other
        links too. Messages for this autopilot alone are not forwarded."""
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if ts is not None:
            return int(ts) not in (0, self.sysid) or (tc is not None and int(tc) not in (0, AUTOPILOT_COMPID))
        return msg.get_type() in ("HEARTBEAT", "STATUSTEXT") and msg.get_srcComponent() != AUTOPILOT_COMPID

    def take_routed(self) -> list[bytes]:
        """The frames to forward to the other links since the last call (see :meth:`_routed_elsewhere`)."""
        out, self.routed = self.routed, []
        return out

    def handle(self, msg, now_us: int) -> list:
        """Handle one decoded message; returns the replies (never raises)."""
        self.now_us = max(self.now_us, int(now_us))
        try:
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                self.counters["unhandled"] += 1
                t = msg.get_type()
                self.unhandled_types[t] = self.unhandled_types.get(t, 0) + 1
            else:
                handler(self, msg)
        except Exception:  # a handler bug must not kill the process: count it
            self.counters["handler_ex"] += 1
        return self._take_outbox()

    def _targets_me(self, msg, allow_broadcast: bool = True) -> bool:
        ts = getattr(msg, "target_system", self.sysid)
        tc = getattr(msg, "target_component", AUTOPILOT_COMPID)
        ok_sys = ts == self.sysid or (allow_broadcast and ts == 0)
        ok_comp = tc in (AUTOPILOT_COMPID, 0)
        if not (ok_sys and ok_comp):
            self.counters["wrong_tgt"] += 1
            return False
        return True

    def _reply_target(self, msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    # SET_ATTITUDE_TARGET ----------------------------------------------------
    def _on_set_attitude_target(self, msg) -> None:
        if not self._targets_me(msg, allow_broadcast=False):
            return
        mask = int(msg.type_mask)
        prev = self.setpoint
        st = self._last_state
        roll = prev.roll_rad if prev else (st.roll_rad if st else 0.0)
        pitch = prev.pitch_rad if prev else (st.pitch_rad if st else 0.0)
        thr = prev.throttle if prev else (st.throttle if st else self.config.trim_throttle)
        if not mask & ATT_IGNORE_ATTITUDE:
            q = [float(v) for v in msg.q]
            if len(q) != 4 or not all(math.isfinite(v) for v in q):
                self.counters["bad_setpt"] += 1
                return
            norm = math.sqrt(sum(v * v for v in q))
            if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
                self.counters["bad_setpt"] += 1
                return
            roll, pitch = quaternion_to_roll_pitch(tuple(v / norm for v in q))
        if not mask & ATT_IGNORE_THRUST:
            t = float(msg.thrust)
            if not (math.isfinite(t) and 0.0 <= t <= 1.0):
                self.counters["bad_setpt"] += 1
                return
            thr = t
        self.offboard.setpoint(self.now_us)  # PX4 counts the stream in any mode
        if self.mode != MODE_GUIDED:
            self.counters["ign_mode"] += 1
            return
        p = self.params
        lim_roll = math.radians(p.get("LIM_ROLL_CD") / 100.0)
        pmax = math.radians(p.get("LIM_PITCH_MAX") / 100.0)
        pmin = math.radians(p.get("LIM_PITCH_MIN") / 100.0)
        r_c = min(max(roll, -lim_roll), lim_roll)
        p_c = min(max(pitch, pmin), pmax)
        if r_c != roll or p_c != pitch:
            self.counters["clamp_setp"] += 1
        self.counters["setpoints"] += 1
        self.setpoint = GuidedSetpoint(r_c, p_c, thr, self.now_us)
        self.guided_target_enu = None

    def request_mode(self, mode: int | None, reason: str = "") -> int:
        """A mode change asked for over MAVLink: the MAV_RESULT (px4: OFFBOARD needs a setpoint stream)."""
        if mode is None or mode not in SUPPORTED_MODES:
            return mavlink.MAV_RESULT_FAILED
        if (self.dialect is dialects.PX4 and mode == MODE_GUIDED and self.mode != MODE_GUIDED
                and not self.offboard.streaming(self.now_us)):
            self.counters["ofb_rej"] += 1
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if mode == self.mode and mode == MODE_GUIDED and self.dialect is dialects.PX4:
            return mavlink.MAV_RESULT_ACCEPTED  # PX4: already in OFFBOARD, setpoints kept
        return mavlink.MAV_RESULT_ACCEPTED if self.set_mode(mode, None, reason) else mavlink.MAV_RESULT_FAILED

    # guided position targets --------------------------------------------------
    def _geo_to_enu(self, lat: float, lon: float, alt: float, frame: int) -> tuple[float, float, float] | None:
        """Mission-ENU point (m) of a global position; altitude relative to home in the
        RELATIVE_ALT frames, AMSL in the GLOBAL frames; None for other frames or bad values."""
        if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
            return None
        if frame in waypoints.RELATIVE_FRAMES:
            amsl = self.home_geo[2] + alt
        elif frame in waypoints.AMSL_FRAMES:
            amsl = alt
        else:
            return None
        c = self.config
        e, n, u = frames.geodetic_to_enu(lat, lon, amsl, c.origin_lat_deg, c.origin_lon_deg, c.origin_alt_m)
        return float(e), float(n), float(u)

    def _item_enu(self, item: waypoints.MissionItem) -> tuple[float, float, float]:
        p = self._geo_to_enu(item.lat_deg, item.lon_deg, item.alt_m, item.frame)
        if p is None:  # checked on upload; a positionless flown item holds the current point
            st = self._last_state
            return tuple(float(v) for v in st.position_enu_m) if st is not None else (0.0, 0.0, 100.0)
        return p

    def set_guided_target(self, target_enu: tuple[float, float, float]) -> None:
        """Fly to ``target_enu`` (mission ENU, m) and loiter there (GUIDED, ArduPlane's guided point)."""
        self.guided_target_enu = tuple(float(v) for v in target_enu)
        self.setpoint = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Guided target set")

    def _on_set_position_target_global_int(self, msg) -> None:
        if not self._targets_me(msg, allow_broadcast=False):
            return
        if int(msg.type_mask) & 0b111:  # position ignored: velocity/accel targets not flown
            self.counters["unhandled"] += 1
            return
        p = self._geo_to_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt), int(msg.coordinate_frame))
        if p is None:
            self.counters["bad_setpt"] += 1
            return
        self.offboard.setpoint(self.now_us)  # PX4: position setpoints feed the offboard signal too
        if self.mode != MODE_GUIDED:
            self.counters["ign_mode"] += 1
            return
        self.counters["setpoints"] += 1
        self.guided_target_enu = p
        self.setpoint = None

    # modes / commands --------------------------------------------------------
    def _note_mode_request(self, msg) -> None:
        """Issue 12: who asked for a mode (SET_MODE / DO_SET_MODE), for the stats: (sim time s,
        "sysid/compid") in :attr:`mode_requests`."""
        self.mode_requests.append((self.now_us / 1e6, f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"))

    def _on_set_mode(self, msg) -> None:
        if not self._targets_me(msg):
            return
        self._note_mode_request(msg)
        result = mavlink.MAV_RESULT_FAILED
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.request_mode(self.dialect.decode(msg.custom_mode))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.counters["bad_cmd"] += 1
        ts, tc = self._reply_target(msg)
        self._outbox.append(self.mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, result, 0, 0, ts, tc))

    def _on_command_long(self, msg) -> None:
        if not self._targets_me(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg, int(msg.command), params)

    def _on_command_int(self, msg) -> None:
        if not self._targets_me(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
        self._command(msg, int(msg.command), params)

    def _ack(self, msg, command: int, result: int) -> None:
        ts, tc = self._reply_target(msg)
        self._outbox.append(self.mav.command_ack_encode(command, result, 0, 0, ts, tc))

    def _command(self, msg, cmd: int, p: list[float]) -> None:
        M = mavlink
        result = M.MAV_RESULT_UNSUPPORTED
        follow: list = []
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(p[0], p[1])
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            self._note_mode_request(msg)
            # NaN / inf parameters are refused (int() of them raised: found by scripts/fuzz_links.py)
            result = M.MAV_RESULT_FAILED
            if all(math.isfinite(v) for v in p[:3]) and int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                if self.dialect is dialects.PX4:  # param2 main mode, param3 sub mode (PX4's form)
                    want = self.dialect.decode_main_sub(int(p[1]) & 0xFF, int(p[2]) & 0xFF)
                else:
                    want = self.dialect.decode(int(p[1]))
                result = self.request_mode(want)
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            result = self._reposition(msg, p)
        elif cmd in (M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_MISSION_START):
            seq = p[0] if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT else max(1.0, p[0])
            ok = math.isfinite(seq) and self.mission.set_current(int(seq))
            if ok and cmd == M.MAV_CMD_MISSION_START:
                ok = self.request_mode(MODE_AUTO) == M.MAV_RESULT_ACCEPTED
            elif ok and self.mode == MODE_AUTO and self._last_state is not None:
                self.auto.start(self._last_state.position_enu_m)
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(MODE_RTL, None)
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            self.set_mode(MODE_LOITER, None)
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(p[0], p[1])
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            # MESSAGE_INTERVAL of the asking link: > 0 streaming, -1 off, 0 not available
            name = self._msg_name(p[0])
            if name is None:
                if math.isfinite(p[0]) and 0 <= p[0] < 2**24:
                    follow.append(self.mav.message_interval_encode(int(p[0]), 0))
                result = M.MAV_RESULT_DENIED
            else:
                interval = self.links.scheduler(self._link).interval_us.get(name, 0)
                follow.append(self.mav.message_interval_encode(int(p[0]), interval if interval else -1))
                result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            name = self._msg_name(p[0])
            if name is None or self._last_state is None and name != "AUTOPILOT_VERSION":
                result = M.MAV_RESULT_DENIED
            else:
                built = self._builders[name](self._last_state, self.now_us)
                follow.extend(built if isinstance(built, list) else [built])
                result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            follow.append(self._autopilot_version(self._last_state, self.now_us))
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            follow.append(self._home_position(self._last_state, self.now_us))
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_DO_SET_HOME:
            result = self._set_home(p)
        if result == M.MAV_RESULT_UNSUPPORTED:
            self.counters["unsup_cmd"] += 1
            self.unsupported_commands[cmd] = self.unsupported_commands.get(cmd, 0) + 1
        elif result != M.MAV_RESULT_ACCEPTED:
            self.counters["bad_cmd"] += 1
        self._ack(msg, cmd, result)
        self._outbox.extend(follow)

    def _msg_name(self, msgid: float) -> str | None:
        if not math.isfinite(msgid):
            return None
        cls = mavlink.mavlink_map.get(int(msgid))
        if cls is None or cls.msgname not in self._builders:
            return None
        return cls.msgname

    def _set_message_interval(self, msgid: float, interval_us: float) -> int:
        name = self._msg_name(msgid)
        if name is None or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED
        iv = int(interval_us)
        over, sched = self.links.overrides(self._link), self.links.scheduler(self._link)
        if iv == 0:  # default rate
            over.pop(name, None)
            pname = next((k for k, v in STREAM_RATE_PARAMS.items() if v == name), None)
            sched.set_rate_hz(name, self.params.get(pname) if pname else 0.0, self.now_us)
        elif iv < 0:
            over[name] = -1
            sched.set_rate_hz(name, 0.0)
        else:
            iv = max(iv, 1000)  # at most 1 kHz
            over[name] = iv
            sched.set_interval_us(name, iv, self.now_us)
        return mavlink.MAV_RESULT_ACCEPTED

    def _arm_disarm(self, arm: float, force: float) -> int:
        """COMPONENT_ARM_DISARM: param1 1 arm / 0 disarm; disarming while flying is refused
        (MAV_RESULT_FAILED) unless param2 is 21196, as ArduPlane does."""
        M = mavlink
        if arm == 1.0:
            if not self.armed:
                self.statustext(M.MAV_SEVERITY_INFO, "Throttle armed")
            self.armed = True
            return M.MAV_RESULT_ACCEPTED
        if arm != 0.0:
            return M.MAV_RESULT_DENIED
        st = self._last_state
        flying = st is not None and st.airspeed_mps > FLYING_AIRSPEED_MPS \
            and float(st.position_enu_m[2]) - self.home_enu_m[2] > FLYING_HEIGHT_M
        if self.armed and flying and force != ARM_FORCE_MAGIC:
            self.counters["arm_rej"] += 1
            self.statustext(M.MAV_SEVERITY_WARNING, "Disarm refused: flying (force: param2 21196)")
            return M.MAV_RESULT_FAILED
        if self.armed:
            self.statustext(M.MAV_SEVERITY_INFO, "Throttle disarmed")
        self.armed = False
        return M.MAV_RESULT_ACCEPTED

    def _reposition(self, msg, p: list[float]) -> int:
        """DO_REPOSITION (COMMAND_INT, frame of the message): fly to and loiter at x/y/z; accepted in
        GUIDED, or from any mode with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (param2 bit 0)."""
        M = mavlink
        if msg.get_type() != "COMMAND_INT":
            return M.MAV_RESULT_UNSUPPORTED  # as ArduPlane: COMMAND_INT only (the frame is needed)
        target = self._geo_to_enu(p[4], p[5], p[6], int(msg.frame))
        if target is None:
            return M.MAV_RESULT_DENIED
        change = math.isfinite(p[1]) and int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode != MODE_GUIDED:
            if not change or self.request_mode(MODE_GUIDED) != M.MAV_RESULT_ACCEPTED:
                return M.MAV_RESULT_DENIED
        self.set_guided_target(target)
        return M.MAV_RESULT_ACCEPTED

    def _set_home(self, p: list[float]) -> int:
        st = self._last_state
        if p[0] == 1.0:
            if st is None:
                return mavlink.MAV_RESULT_FAILED
            e, n, u = (float(v) for v in st.position_enu_m)
        else:
            lat, lon, alt = p[4], p[5], p[6]
            if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
                return mavlink.MAV_RESULT_DENIED
            e, n, u = (float(v) for v in frames.geodetic_to_enu(
                lat, lon, alt, self.config.origin_lat_deg, self.config.origin_lon_deg, self.config.origin_alt_m))
        self.home_enu_m = (e, n, u)
        lat, lon, alt = self._geodetic(np.array([e, n, u]))
        self.home_geo = (lat, lon, alt)
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Home set")
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg) -> None:
        if not self._targets_me(msg):
            return
        sid, rate, on = int(msg.req_stream_id), float(msg.req_message_rate), int(msg.start_stop)
        names: tuple[str, ...] = ()
        if sid == mavlink.MAV_DATA_STREAM_ALL:
            names = tuple(n for g in DATA_STREAM_GROUPS.values() for n in g)
        else:
            names = DATA_STREAM_GROUPS.get(sid, ())
        if not names:
            self.counters["bad_cmd"] += 1
            return
        over, sched = self.links.overrides(self._link), self.links.scheduler(self._link)
        for name in names:
            hz = rate if on else 0.0
            if hz > 0:
                over[name] = int(1e6 / hz)
                sched.set_rate_hz(name, hz, self.now_us)
            else:
                over[name] = -1
                sched.set_rate_hz(name, 0.0)

    def _on_autopilot_version_request(self, msg) -> None:
        if self._targets_me(msg):
            self._outbox.append(self._autopilot_version(self._last_state, self.now_us))

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our time (ns since boot)
            self._outbox.append(self.mav.timesync_encode(self.now_us * 1000, msg.ts1))

    # parameters ---------------------------------------------------------------
    def _param_value(self, index: int):
        name = self.params.name_at(index)
        return self.mav.param_value_encode(name.encode("ascii"), self.params.get(name),
                                           mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index)

    def _on_param_request_list(self, msg) -> None:
        if not self._targets_me(msg):
            return
        for i in range(len(self.params)):
            self._outbox.append(self._param_value(i))

    def _on_param_request_read(self, msg) -> None:
        if not self._targets_me(msg):
            return
        idx = int(msg.param_index)
        if idx < 0:
            name = _text(msg.param_id)
            if name not in self.params:
                self.counters["param_rej"] += 1
                return
            idx = self.params.index_of(name)
        elif idx >= len(self.params):
            self.counters["param_rej"] += 1
            return
        self._outbox.append(self._param_value(idx))

    def _on_param_set(self, msg) -> None:
        if not self._targets_me(msg):
            return
        name = _text(msg.param_id)
        if name not in self.params:
            self.counters["param_rej"] += 1
            return
        try:
            self.params.set(name, msg.param_value)
        except ParamRejected as exc:
            self.counters["param_rej"] += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, str(exc)[:50])
        self._outbox.append(self._param_value(self.params.index_of(name)))

    # missions (sitl.waypoints): upload, download, clear, set current; guided items
    def _on_mission_request_list(self, msg) -> None:
        if self._targets_me(msg):
            self._outbox.extend(self.mission.on_request_list(msg))

    def _mission_changed(self, version_before: int) -> None:
        """A new (or no) mission while in AUTO: fly the new one from item 1, or loiter here."""
        if self.mission.version == version_before or self.mode != MODE_AUTO or self._last_state is None:
            return
        st = self._last_state
        if not self.auto.start(st.position_enu_m):
            self.loiter_center = (float(st.position_enu_m[0]), float(st.position_enu_m[1]))
            self.hold_alt_m = float(st.position_enu_m[2])

    def _on_mission_clear_all(self, msg) -> None:
        if self._targets_me(msg):
            v = self.mission.version
            self._outbox.extend(self.mission.on_clear_all(msg))
            self._mission_changed(v)

    def _on_mission_count(self, msg) -> None:
        if self._targets_me(msg):
            v = self.mission.version
            self._outbox.extend(self.mission.on_count(msg, self.now_us))
            self._mission_changed(v)

    def _on_mission_request(self, msg) -> None:
        if self._targets_me(msg):
            self._outbox.extend(self.mission.on_request(msg))

    def _on_mission_set_current(self, msg) -> None:
        if not self._targets_me(msg):
            return
        if self.mission.set_current(int(msg.seq)):
            if self.mode == MODE_AUTO and self._last_state is not None:
                self.auto.start(self._last_state.position_enu_m)
            self._outbox.append(self.mission.current_message())
        else:
            self.counters["bad_cmd"] += 1

    def _on_mission_item(self, msg) -> None:
        """MISSION_ITEM(_INT): an upload item, or (current == 2) a guided point as ArduPlane takes
        it: accepted in GUIDED only (MISSION_ACK ACCEPTED / ERROR)."""
        if not self._targets_me(msg):
            return
        if int(msg.current) != 2:
            v = self.mission.version
            self._outbox.extend(self.mission.on_item(msg, self.now_us))
            self._mission_changed(v)
            return
        ts, tc = self._reply_target(msg)
        item = waypoints.item_from_message(msg)
        target = self._geo_to_enu(item.lat_deg, item.lon_deg, item.alt_m, item.frame)
        ok = target is not None and self.mode == MODE_GUIDED and item.command == waypoints.NAV_WAYPOINT
        if ok:
            self.set_guided_target(target)
        else:
            self.counters["bad_cmd"] += 1
        self._outbox.append(self.mav.mission_ack_encode(
            ts, tc, mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_ERROR, 0))

    def _on_ftp(self, msg) -> None:
        """MAVLink FTP is not offered: NAK every request so that GCSs fall back at once
        (FileNotFound for OpenFileRO, which MAVProxy uses for the parameter file)."""
        if not self._targets_me(msg):
            return
        payload = bytes(msg.payload)
        if len(payload) < FTP_HEADER_LEN:
            self.counters["bad_cmd"] += 1
            return
        seq, session, opcode = payload[0] | (payload[1] << 8), payload[2], payload[3]
        err = FTP_ERR_FILE_NOT_FOUND if opcode == FTP_OP_OPEN_FILE_RO else FTP_ERR_UNKNOWN_COMMAND
        reply = bytearray(251)
        nseq = (seq + 1) % 65536
        reply[0], reply[1], reply[2], reply[3] = nseq & 0xFF, nseq >> 8, session, FTP_OP_NAK
        reply[4], reply[5] = 1, opcode
        reply[FTP_HEADER_LEN] = err
        ts, tc = self._reply_target(msg)
        self._outbox.append(self.mav.file_transfer_protocol_encode(0, ts, tc, list(reply)))

    def _on_ignore(self, msg) -> None:
        """Messages a GCS sends that need no answer (its own HEARTBEAT, SYSTEM_TIME, ...)."""

    _handlers: dict[str, Callable] = {
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "SET_MODE": _on_set_mode,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
        "AUTOPILOT_VERSION_REQUEST": _on_autopilot_version_request,
        "TIMESYNC": _on_timesync,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "MISSION_COUNT": _on_mission_count,
        "MISSION_ITEM_INT": _on_mission_item,
        "MISSION_ITEM": _on_mission_item,
        "MISSION_REQUEST_INT": _on_mission_request,
        "MISSION_REQUEST": _on_mission_request,
        "MISSION_SET_CURRENT": _on_mission_set_current,
        "MISSION_ACK": _on_ignore,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_set_position_target_global_int,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
        "HEARTBEAT": _on_ignore,
        "SYSTEM_TIME": _on_ignore,
    }

    # ------------------------------------------------------------------ message builders
    def _geodetic(self, p_enu: np.ndarray) -> tuple[float, float, float]:
        """Geodetic position of an ENU point (memoised for the last point: one tick's builders share it)."""
        if self._geo_memo is not None and self._geo_memo[0] is p_enu:
            return self._geo_memo[1]
        c = self.config
        lat, lon, alt = frames.enu_to_geodetic(np.asarray(p_enu, dtype=float), c.origin_lat_deg,
                                               c.origin_lon_deg, c.origin_alt_m)
        out = (float(lat), float(lon), float(alt))
        self._geo_memo = (p_enu, out)
        return out

    def base_mode(self) -> int:
        M = mavlink
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode != MODE_MANUAL:
            bm |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            bm |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (MODE_GUIDED, MODE_RTL, MODE_LOITER, MODE_AUTO):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode == MODE_AUTO:
            bm |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if self.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    def _heartbeat(self, st, now_us):
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING, self.dialect.autopilot,
                                         self.base_mode(), self.dialect.encode(self.mode), status, 3)

    def _sys_status(self, st, now_us):
        errors = min(65535, self.counters["bad_frames"] + self.counters["trunc"])
        return self.mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS | _HEALTH_ONLY, 0, 12600, -1, -1, 0, errors, 0, 0, 0, 0)

    def _attitude(self, st, now_us):
        return self.mav.attitude_encode(now_us // 1000, st.roll_rad, st.pitch_rad,
                                        _wrap_pi(st.yaw_rad), st.rollspeed_rps, st.pitchspeed_rps,
                                        st.yawspeed_rps)

    def _attitude_quaternion(self, st, now_us):
        q = roll_pitch_yaw_to_quaternion(st.roll_rad, st.pitch_rad, st.yaw_rad)
        return self.mav.attitude_quaternion_encode(now_us // 1000, q[0], q[1], q[2], q[3],
                                                   st.rollspeed_rps, st.pitchspeed_rps, st.yawspeed_rps)

    def _ekf_enu(self, p_enu: np.ndarray) -> np.ndarray:
        """A mission-ENU point (m) in this autopilot's EKF-origin ENU frame (m).

        Via the geodetic position (flat-earth, companion.frames, as ArduPilot's
        Location::get_distance_NED); the identity when the EKF origin is the mission origin.
        """
        p = np.asarray(p_enu, dtype=float)
        if self._ekf_is_origin:
            return p
        lat, lon, alt = self._geodetic(p_enu)
        return frames.geodetic_to_enu(lat, lon, alt, *self.ekf_origin)

    def _local_position(self, st, now_us):
        p = frames.enu_to_ned(self._ekf_enu(st.position_enu_m))
        v = frames.enu_to_ned(np.asarray(st.velocity_enu_mps, dtype=float))
        return self.mav.local_position_ned_encode(now_us // 1000, float(p[0]), float(p[1]), float(p[2]),
                                                  float(v[0]), float(v[1]), float(v[2]))

    def _global_position(self, st, now_us):
        lat, lon, alt = self._geodetic(st.position_enu_m)
        v = frames.enu_to_ned(np.asarray(st.velocity_enu_mps, dtype=float))
        rel = alt - self.home_geo[2]
        return self.mav.global_position_int_encode(
            now_us // 1000, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round(rel * 1000)), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100),
            int(round(math.degrees(st.yaw_rad) * 100)) % 36000)

    def _sim_state(self, st, now_us):
        """SITL truth (issue 15): ``truth_source()`` (the flight model's true state) when set, else ``st``."""
        ts = self.truth_source() if self.truth_source is not None else st
        return sim_state_message(self.mav, ts, *self._geodetic(ts.position_enu_m))

    def _vfr_hud(self, st, now_us):
        v = np.asarray(st.velocity_enu_mps, dtype=float)
        gs = float(math.hypot(v[0], v[1]))
        _, _, alt = self._geodetic(st.position_enu_m)
        hdg = int(round(math.degrees(st.yaw_rad))) % 360
        return self.mav.vfr_hud_encode(float(st.airspeed_mps), gs, hdg, int(round(100 * st.throttle)),
                                       alt, float(v[2]))

    def _system_time(self, st, now_us):
        unix = self.config.unix_time_us(now_us) if self.config.unix_time_us else DEFAULT_EPOCH_US + now_us
        return self.mav.system_time_encode(int(unix), (now_us // 1000) % 2**32)

    def _gps_raw(self, st, now_us):
        lat, lon, alt = self._geodetic(st.position_enu_m)
        v = np.asarray(st.velocity_enu_mps, dtype=float)
        gs = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100)) % 36000
        return self.mav.gps_raw_int_encode(now_us, mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                           int(round(lon * 1e7)), int(round(alt * 1000)), 100, 100,
                                           int(round(gs * 100)), cog, 12)

    def _ext_state(self, st, now_us):
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, mavlink.MAV_LANDED_STATE_IN_AIR)

    def _gps_global_origin(self, st, now_us):
        lat, lon, alt = self.ekf_origin
        return self.mav.gps_global_origin_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                 int(round(alt * 1000)), now_us)

    def _mission_current(self, st, now_us):
        return self.mission.current_message()

    def _home_position(self, st, now_us):
        lat, lon, alt = self.home_geo
        e, n, u = (float(v) for v in self._ekf_enu(np.array(self.home_enu_m, dtype=float)))
        return self.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                             n, e, -u, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, now_us)

    def _autopilot_version(self, st, now_us):
        M = mavlink
        caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        return self.mav.autopilot_version_encode(caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, self.sysid)

    def _stats_messages(self, st, now_us):
        return [self.mav.named_value_int_encode((now_us // 1000) % 2**32, k.encode("ascii"), min(v, 2**31 - 1))
                for k, v in self.stats().items()]


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(float(v)))))
