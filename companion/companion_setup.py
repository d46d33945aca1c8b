"""Companion start-up (issue 12 items 1, 3-5): profile, dialect and authority from the command line,
the telemetry streams to request, the start-up checks, the navigation state in the mission frame,
and the realtime setpoint repeater. Shell-side glue of :mod:`companion.companion_proc`; the math is
in :mod:`companion.geodetic`, :mod:`companion.authority`, :mod:`companion.dialect`.

Profiles (``--profile``):

* ``hardware`` (the default when ``--clock`` is not given): realtime clock, no lockstep, the
  autopilot's guided-timeout fallback is never retaken, every stream of
  :data:`companion.streams.DEFAULT_STREAM_RATES_HZ` requested, engage by command (default).
* ``sitl`` (what the launcher passes): ``--clock`` as given, retake allowed (scenario
  ``failsafe.retake_after_timeout``, default true), the SITL stream set, engage at mission start.
"""

from __future__ import annotations

import argparse
import logging
import threading

import numpy as np

from companion import frames
from companion.usage import UsageError
from companion.authority import Authority, AuthorityConfig
from companion.dialect import AutopilotDialect, dialect
from companion.geodetic import GeodeticOrigin, enu_state_from_global_position_int, position_source
from companion.streams import DEFAULT_STREAM_RATES_HZ

__all__ = ["add_authority_args", "resolve_profile", "make_dialect", "make_authority", "stream_rates_hz",
           "startup_checks", "wait_autopilot_heartbeat", "AUTOPILOT_HEARTBEAT_WAIT_S", "nav_fix",
           "SetpointRepeater", "SITL_STREAM_RATES_HZ", "STATUSTEXT_FALLBACK"]

log = logging.getLogger("companion.setup")

#: SITL profile: what the companion flies on and what a tlog needs for mavflighttime / mavtogpx
#: (GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD, SYS_STATUS), at rates a 2-core lockstep run affords, Hz
SITL_STREAM_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 10.0, "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 10.0, "VFR_HUD": 4.0,
    "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0,
}

#: STATUSTEXT fragments by which the Skyweave SITL announces its own setpoint-timeout fallback
#: (``fallback_reported`` of the authority; a real ArduPlane loiters in GUIDED and says nothing)
STATUSTEXT_FALLBACK: tuple[str, ...] = ("setpoint timeout", "Offboard signal lost")


def add_authority_args(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    ap.add_argument("--profile", choices=("hardware", "sitl"), default=None,
                    help="hardware (default without --clock): realtime, no retake after timeout, streams "
                         "requested, start-up checks; sitl: what the mission launcher uses")
    ap.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                    help="autopilot dialect: mode table, companion mode (GUIDED / OFFBOARD), pre-stream")
    ap.add_argument("--engage", choices=("mission-start", "command", "rc"), default=None,
                    help="how authority is taken: at mission start (sitl default), by MAV_CMD_USER_1 / the "
                         "engage parameter (hardware default; always accepted), or by an RC switch")
    ap.add_argument("--rc-channel", type=int, default=None, metavar="N",
                    help="RC channel of the engage switch (--engage rc; 1..18)")
    ap.set_defaults(clock=None)
    return ap


def resolve_profile(args: argparse.Namespace) -> argparse.Namespace:
    """Fill ``profile`` / ``clock`` / ``engage`` (in place; returns ``args``). ValueError ``<field>: <problem>``."""
    if args.profile is None:
        args.profile = "hardware" if args.clock is None else "sitl"
    if args.clock is None:
        args.clock = "realtime"
    if args.profile == "hardware" and args.clock != "realtime":
        raise UsageError("--clock", "the hardware profile runs realtime only (lockstep is the SITL's)")
    if args.engage is None:
        args.engage = "mission-start" if args.profile == "sitl" else "command"
    if args.engage == "rc" and args.rc_channel is None:
        raise UsageError("--rc-channel", "--engage rc needs the RC channel of the engage switch")
    if args.rc_channel is not None and not 1 <= args.rc_channel <= 18:
        raise UsageError("--rc-channel", f"must be 1..18, got {args.rc_channel}")
    return args


def make_dialect(args, guided_timeout_s: float | None) -> AutopilotDialect:
    """The ``--autopilot`` dialect; ArduPlane with the scenario's GUID_TIMEOUT when it sets one."""
    if args.autopilot == "ardupilot" and guided_timeout_s is not None:
        return dialect("ardupilot", guid_timeout_s=float(guided_timeout_s))
    return dialect(args.autopilot)


def make_authority(args, fs, dia: AutopilotDialect) -> Authority:
    """Authority of the profile: retake per ``failsafe.retake_after_timeout`` (None: profile default)."""
    kw = {"rc_channel": args.rc_channel if args.engage == "rc" else None}
    if fs.retake_after_timeout is not None:
        kw["retake_after_timeout"] = bool(fs.retake_after_timeout)
    cfg = (AuthorityConfig.sitl if args.profile == "sitl" else AuthorityConfig.hardware)(**kw)
    return Authority(cfg, dia)


def stream_rates_hz(profile: str, engage: str = "command") -> dict[str, float]:
    """Streams to request (Hz): the profile's set; RC_CHANNELS in the SITL only for ``--engage rc``."""
    rates = dict(SITL_STREAM_RATES_HZ if profile == "sitl" else DEFAULT_STREAM_RATES_HZ)
    if profile == "sitl" and engage == "rc":
        rates["RC_CHANNELS"] = DEFAULT_STREAM_RATES_HZ["RC_CHANNELS"]
    return rates


#: bound on the start-up wait for the autopilot's own HEARTBEAT (s): ArduPilot and PX4 send it at 1 Hz,
#: so 3 periods; behind a router (MAVProxy) the streams can arrive before the first one does
AUTOPILOT_HEARTBEAT_WAIT_S = 3.0


def wait_autopilot_heartbeat(link, timeout_s: float) -> bool:
    """Read the link until the autopilot component's HEARTBEAT has been seen (``link.autopilot_type``
    set), at most ``timeout_s`` s. True when found; False leaves ``autopilot_found = False`` to the
    start-up checks. Without it the checks could run between two 1 Hz HEARTBEATs, after the streams."""
    if link.autopilot_type is not None:
        return True
    link.wait("HEARTBEAT", timeout_s, cond=lambda m: link.autopilot_type is not None)
    return link.autopilot_type is not None


def startup_checks(link, origin: GeodeticOrigin, dia: AutopilotDialect, setpoint_rate_hz: float,
                   uav_id: int) -> dict:
    """The start-up checks (autopilot found, mode, armed, GPS fix, EKF origin, stream rates), logged
    one line each and returned as a record. ValueError if the setpoint rate cannot hold the mode."""
    gps = link.last.get("GPS_RAW_INT")
    src = position_source(link.gps_origin, origin)
    rec = {"kind": "startup-checks", "uav_id": uav_id, "autopilot_found": link.autopilot_type is not None,
           "autopilot_family": link.autopilot_family, "autopilot_type": link.autopilot_type,
           "mode": link.autopilot_mode_name, "armed": bool(link.armed),
           "gps_fix_type": None if gps is None else int(gps.fix_type),
           "ekf_origin": None if link.gps_origin is None else [link.gps_origin.lat_deg, link.gps_origin.lon_deg,
                                                              link.gps_origin.alt_m],
           "position_source": src.message, "position_source_reason": src.reason,
           "stream_method": dict(getattr(link, "stream_method", {})), "setpoint_rate_hz": setpoint_rate_hz}
    for k in ("autopilot_found", "autopilot_family", "mode", "armed", "gps_fix_type", "ekf_origin",
              "position_source_reason", "stream_method", "setpoint_rate_hz"):
        log.info("uav %d start-up check: %s = %s", uav_id, k, rec[k])
    if gps is not None and int(gps.fix_type) < 3:
        log.warning("uav %d: GPS fix type %d (< 3D fix)", uav_id, int(gps.fix_type))
    problem = dia.setpoint_rate_problem(setpoint_rate_hz)
    if problem is not None:
        raise ValueError(f"setpoint_rate: {problem}")
    return rec


def nav_fix(last: dict, origin: GeodeticOrigin, ekf_origin: GeodeticOrigin | None):
    """``(pos_enu_m [3], vel_enu_mps [3], time_boot_s, source)`` of the telemetry in ``last`` in the
    mission ENU frame: LOCAL_POSITION_NED when its EKF origin equals ``origin`` (position_source),
    else GLOBAL_POSITION_INT converted about ``origin`` (WGS-84). None if that message is missing."""
    src = position_source(ekf_origin, origin)
    if src.use_local_ned:
        lp = last.get("LOCAL_POSITION_NED")
        if lp is None:
            return None
        return (np.asarray(frames.ned_to_enu([lp.x, lp.y, lp.z]), dtype=np.float64),
                np.asarray(frames.ned_to_enu([lp.vx, lp.vy, lp.vz]), dtype=np.float64), lp.time_boot_ms / 1000.0,
                src.message)
    g = last.get("GLOBAL_POSITION_INT")
    if g is None:
        return None
    s = enu_state_from_global_position_int(g.lat, g.lon, g.alt, g.relative_alt, g.vx, g.vy, g.vz, origin)
    return np.asarray(s.pos_enu_m, dtype=np.float64), np.asarray(s.vel_enu_mps, dtype=np.float64), \
        g.time_boot_ms / 1000.0, src.message


class SetpointRepeater:
    """Realtime only: re-send the link's last setpoint every ``period_s`` (s) between two cycles,
    so the setpoint rate exceeds PX4's 2 Hz with a 0.5 s guidance period. Stops with
    ``link.stop_setpoints()`` (nothing to repeat) and :meth:`close` (bounded join)."""

    def __init__(self, link, period_s: float) -> None:
        self.link, self.period_s = link, float(period_s)
        self.lock = threading.Lock()
        self.sent = 0
        self._stop = threading.Event()
        self._thr = threading.Thread(target=self._run, name="setpoint-repeat", daemon=True)
        self._thr.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            msg = self.link._last_setpoint
            if msg is None:
                continue
            with self.lock:
                self.link._send(msg)
                self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._thr.join(timeout=2.0 * self.period_s + 1.0)
