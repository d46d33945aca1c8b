"""Telemetry stream rates of the companion's MAVLink link (issue 12 item 2): what to request, how
(MAV_CMD_SET_MESSAGE_INTERVAL per message, REQUEST_DATA_STREAM group as the fallback) and whether
the rates arrived (measured per message over a window). Pure: the link sends and logs.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as _mav

__all__ = ["DEFAULT_STREAM_RATES_HZ", "DATA_STREAM_OF", "message_interval_us", "RateMeter", "StreamShortfall",
           "stream_shortfalls", "MIN_RATE_FRACTION"]

#: what the companion flies on, Hz (ATTITUDE for the attitude loop, positions for the formation,
#: VFR_HUD airspeed, SYS_STATUS / GPS_RAW_INT for the start-up checks, RC_CHANNELS for the RC engage)
DEFAULT_STREAM_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 25.0, "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 10.0, "VFR_HUD": 10.0,
    "SYS_STATUS": 1.0, "GPS_RAW_INT": 2.0, "RC_CHANNELS": 2.0,
}

#: message -> the REQUEST_DATA_STREAM group that carries it on ArduPilot (its SRn_* groups)
DATA_STREAM_OF: dict[str, int] = {
    "SYS_STATUS": _mav.MAV_DATA_STREAM_EXTENDED_STATUS, "GPS_RAW_INT": _mav.MAV_DATA_STREAM_EXTENDED_STATUS,
    "RC_CHANNELS": _mav.MAV_DATA_STREAM_RC_CHANNELS, "GLOBAL_POSITION_INT": _mav.MAV_DATA_STREAM_POSITION,
    "LOCAL_POSITION_NED": _mav.MAV_DATA_STREAM_POSITION, "ATTITUDE": _mav.MAV_DATA_STREAM_EXTRA1,
    "VFR_HUD": _mav.MAV_DATA_STREAM_EXTRA2,
}

#: a stream is met when it arrives at this fraction of the requested rate or more
MIN_RATE_FRACTION: float = 0.8


def message_interval_us(rate_hz: float) -> int:
    """SET_MESSAGE_INTERVAL param2 for ``rate_hz``: interval in us (> 0); ValueError otherwise."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not math.isfinite(rate_hz) \
            or rate_hz <= 0:
        raise ValueError(f"stream rate must be a finite number > 0 Hz, got {rate_hz!r}")
    return max(1, int(round(1e6 / float(rate_hz))))


class RateMeter:
    """Measured rate per message type over the last ``window_s`` (s).

    Each sample carries the message's own time (``time_boot_ms`` / 1000 where it has one, s) and the
    receive time (the link's clock, s). The rate of a type is ``(n - 1) / (t_last - t_first)`` over
    its samples of the window (source times: bursts of a lockstep drain do not inflate it), and 0
    when its last sample was received more than ``window_s`` ago."""

    def __init__(self, window_s: float = 5.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.window_s = float(window_s)
        self._s: dict[str, collections.deque] = {}

    def add(self, name: str, rx_s: float, src_s: float | None = None) -> None:
        q = self._s.setdefault(name, collections.deque())
        q.append((rx_s if src_s is None else float(src_s), float(rx_s)))
        while q and q[-1][0] - q[0][0] > self.window_s:
            q.popleft()
        while q and q[0][0] > q[-1][0]:         # source clock went back (autopilot reboot): restart
            q.popleft()

    def rates_hz(self, now_rx_s: float) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, q in self._s.items():
            if not q or now_rx_s - q[-1][1] > self.window_s:
                out[name] = 0.0
                continue
            span = q[-1][0] - q[0][0]
            out[name] = (len(q) - 1) / span if span > 0 and len(q) >= 2 else 0.0
        return out


@dataclass(frozen=True)
class StreamShortfall:
    """A stream below ``MIN_RATE_FRACTION`` of its requested rate (Hz)."""

    message: str
    wanted_hz: float
    measured_hz: float

    def __str__(self) -> str:
        return f"{self.message}: {self.measured_hz:.1f} Hz measured, {self.wanted_hz:g} Hz requested"


def stream_shortfalls(measured_hz: dict[str, float], wanted_hz: dict[str, float],
                      min_fraction: float = MIN_RATE_FRACTION) -> list[StreamShortfall]:
    """The requested streams measured below ``min_fraction`` of their rate (missing ones count as 0 Hz)."""
    return [StreamShortfall(n, float(w), float(measured_hz.get(n, 0.0))) for n, w in wanted_hz.items()
            if measured_hz.get(n, 0.0) < min_fraction * w - 1e-9]
