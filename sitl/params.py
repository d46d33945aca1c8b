"""Parameter table of the SITL autopilot (the MAVLink parameter protocol's data).

Pure Python, no pymavlink. Each parameter has an ArduPilot-style id (at most 16
characters), a default, an inclusive range and a read-only flag. Values are
``float`` (sent as MAV_PARAM_TYPE_REAL32). A set outside the range, NaN/inf or on
a read-only parameter is refused with :class:`ParamRejected`; the MAVLink layer
then answers with the unchanged value, which is how the parameter protocol says
"refused".

Names follow ArduPlane where ArduPlane has the same meaning (``GUID_TIMEOUT``,
``WP_LOITER_RAD``, ``SYSID_THISMAV``, ``LIM_ROLL_CD``); stream rates are
``SR_<stream>`` in Hz (ArduPilot's SRn_* group stream rates, here per message).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator

#: Longest MAVLink parameter id (char[16]).
PARAM_ID_MAX_LEN: int = 16


class ParamRejected(ValueError):
    """A PARAM_SET that the table refuses (unknown, read-only, non-finite, out of range)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: id, default, inclusive range [min_value, max_value], units, help."""

    name: str
    default: float
    min_value: float
    max_value: float
    units: str = ""
    doc: str = ""
    read_only: bool = False

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > PARAM_ID_MAX_LEN:
            raise ValueError(f"parameter name {self.name!r} must have 1..{PARAM_ID_MAX_LEN} characters")
        if not (self.min_value <= self.default <= self.max_value):
            raise ValueError(f"parameter {self.name}: default {self.default} outside "
                             f"[{self.min_value}, {self.max_value}]")


#: Stream rate parameters: param id -> MAVLink message name it drives.
STREAM_RATE_PARAMS: dict[str, str] = {
    "SR_HEARTBEAT": "HEARTBEAT",
    "SR_SYS_STATUS": "SYS_STATUS",
    "SR_ATTITUDE": "ATTITUDE",
    "SR_LOCAL_POS": "LOCAL_POSITION_NED",
    "SR_GLOBAL_POS": "GLOBAL_POSITION_INT",
    "SR_VFR_HUD": "VFR_HUD",
    "SR_SYSTEM_TIME": "SYSTEM_TIME",
    "SR_GPS_RAW": "GPS_RAW_INT",
    "SR_EXT_STATE": "EXTENDED_SYS_STATE",
    "SR_STATS": "NAMED_VALUE_INT",
    "SR_HOME_POS": "HOME_POSITION",
    "SR_GPS_ORIGIN": "GPS_GLOBAL_ORIGIN",
    "SR_MISSION_CUR": "MISSION_CURRENT",
    "SR_SIM_STATE": "SIM_STATE",
}


def default_specs() -> list[ParamSpec]:
    """The autopilot's parameters with their defaults (see docs/autopilot.md)."""
    rate = dict(min_value=0.0, max_value=120.0, units="Hz")
    return [
        ParamSpec("SYSID_THISMAV", 1.0, 1.0, 255.0, "", "MAVLink system id (1 + instance)", read_only=True),
        ParamSpec("SIM_RATE_HZ", 120.0, 10.0, 2000.0, "Hz", "JSBSim physics rate", read_only=True),
        ParamSpec("GUID_TIMEOUT", 3.0, 0.1, 60.0, "s",
                  "GUIDED: an attitude setpoint holds this long; then LOITER about the current position"),
        ParamSpec("WP_LOITER_RAD", 80.0, 20.0, 1000.0, "m", "loiter radius (LOITER, RTL, GUIDED fallback)"),
        ParamSpec("LIM_ROLL_CD", 4500.0, 500.0, 8000.0, "cdeg", "bank limit; setpoints beyond it are clamped"),
        ParamSpec("LIM_PITCH_MAX", 2500.0, 0.0, 9000.0, "cdeg", "pitch-up limit; setpoints beyond it are clamped"),
        ParamSpec("LIM_PITCH_MIN", -2500.0, -9000.0, 0.0, "cdeg", "pitch-down limit; setpoints beyond it are clamped"),
        ParamSpec("AIRSPEED_CRUISE", 25.0, 5.0, 60.0, "m/s", "airspeed the loiter/level modes hold"),
        ParamSpec("RTL_ALTITUDE", 100.0, 10.0, 2000.0, "m", "RTL altitude above home"),
        ParamSpec("HOME_LAT", 47.397742, -90.0, 90.0, "deg", "home / local-frame origin latitude", read_only=True),
        ParamSpec("HOME_LON", 8.545594, -180.0, 180.0, "deg", "home / local-frame origin longitude", read_only=True),
        ParamSpec("HOME_ALT", 0.0, -500.0, 9000.0, "m", "home / local-frame origin altitude AMSL", read_only=True),
        ParamSpec("SR_HEARTBEAT", 1.0, **rate),
        ParamSpec("SR_SYS_STATUS", 1.0, **rate),
        ParamSpec("SR_ATTITUDE", 25.0, **rate),
        ParamSpec("SR_LOCAL_POS", 25.0, **rate),
        ParamSpec("SR_GLOBAL_POS", 25.0, **rate),
        ParamSpec("SR_VFR_HUD", 4.0, **rate),
        ParamSpec("SR_SYSTEM_TIME", 1.0, **rate),
        ParamSpec("SR_GPS_RAW", 2.0, **rate),
        ParamSpec("SR_EXT_STATE", 1.0, **rate),
        ParamSpec("SR_STATS", 0.0, **rate),
        ParamSpec("SR_HOME_POS", 0.5, **rate),
        ParamSpec("SR_GPS_ORIGIN", 0.5, **rate),
        ParamSpec("SR_MISSION_CUR", 1.0, **rate),
        ParamSpec("SR_SIM_STATE", 0.0, **rate),     # SITL truth (sitl.sim_state; issue 15), off by default
        ParamSpec("WP_RADIUS", 90.0, 1.0, 1000.0, "m",
                  "AUTO: a waypoint is reached within this distance or when its finish line is crossed"),
    ]


class ParamTable:
    """Ordered parameter table with validated sets and change callbacks.

    ``index`` order is the order of the specs (stable across runs, as the
    PARAM_VALUE ``param_index`` requires).
    """

    def __init__(self, specs: list[ParamSpec] | None = None) -> None:
        specs = default_specs() if specs is None else list(specs)
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self._specs: dict[str, ParamSpec] = {s.name: s for s in specs}
        self._order: list[str] = names
        self._values: dict[str, float] = {s.name: float(s.default) for s in specs}
        self._listeners: list[Callable[[str, float], None]] = []

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __iter__(self) -> Iterator[tuple[int, str, float]]:
        for i, name in enumerate(self._order):
            yield i, name, self._values[name]

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def get(self, name: str) -> float:
        return self._values[name]

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._order):
            raise KeyError(index)
        return self._order[index]

    def index_of(self, name: str) -> int:
        return self._order.index(name)

    def on_change(self, callback: Callable[[str, float], None]) -> None:
        """Call ``callback(name, value)`` after every accepted set."""
        self._listeners.append(callback)

    def set(self, name: str, value: float) -> float:
        """Validate and set; returns the stored value; raises :class:`ParamRejected`."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamRejected(f"unknown parameter {name!r}")
        if spec.read_only:
            raise ParamRejected(f"parameter {name} is read-only")
        v = float(value)
        if not math.isfinite(v):
            raise ParamRejected(f"parameter {name}: value {value!r} is not finite")
        if not spec.min_value <= v <= spec.max_value:
            raise ParamRejected(f"parameter {name}: {v} outside [{spec.min_value}, {spec.max_value}]")
        self._values[name] = v
        for cb in self._listeners:
            cb(name, v)
        return v

    def force(self, name: str, value: float) -> None:
        """Set without the read-only check (process start-up: sysid, home, physics rate)."""
        spec = self._specs[name]
        v = float(value)
        if not (math.isfinite(v) and spec.min_value <= v <= spec.max_value):
            raise ValueError(f"parameter {name}: {value!r} outside [{spec.min_value}, {spec.max_value}]")
        self._values[name] = v
        for cb in self._listeners:
            cb(name, v)

    def add(self, spec: ParamSpec) -> None:
        """Append a parameter (e.g. the control-law gains of the physics side)."""
        if spec.name in self._specs:
            raise ValueError(f"duplicate parameter {spec.name}")
        self._specs[spec.name] = spec
        self._order.append(spec.name)
        self._values[spec.name] = float(spec.default)
