"""Flight envelope of the Skyweave fixed-wing UAV as a frozen record.

The figures live in ``aircraft/<name>/envelope.json``. That file is written by
``scripts/aircraft_envelope.py``, which measures them from the JSBSim model
itself (``aircraft/<name>/<name>.xml``); the first committed version was
computed analytically from the same parameters (see ``source`` in the file).

Everything downstream that needs limits (the point-mass kinetics in
:mod:`companion.kinetics`, the setpoint conversion in
:mod:`companion.setpoint`, the AWPF ``fixedwing`` dynamics) takes them from
:func:`load_envelope` so that a figure has exactly one home.

Units are in the field names; angles in radians; ENU frame where a direction
matters (climb rate is positive up).
"""

from __future__ import annotations

import bisect
import json
import math
import os
from dataclasses import MISSING, dataclass, fields
from pathlib import Path

import numpy as np

from companion.constants import GRAVITY_MPS2

#: Environment variable that overrides where the ``aircraft/`` folder is.
AIRCRAFT_DIR_ENV = "SKYWEAVE_AIRCRAFT_DIR"


def aircraft_dir() -> Path:
    """The repository's ``aircraft/`` folder (or ``$SKYWEAVE_AIRCRAFT_DIR``)."""
    env = os.environ.get(AIRCRAFT_DIR_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "aircraft"


def _interp(x, xs: tuple[float, ...], ys: tuple[float, ...]):
    """np.interp semantics; pure Python for a float/int ``x`` (NaN propagates)."""
    if isinstance(x, np.ndarray) and x.ndim == 0:
        x = float(x)
    if isinstance(x, (float, int)) and not isinstance(x, bool):
        if x != x:
            return float("nan")
        if x <= xs[0]:
            return ys[0]
        if x >= xs[-1]:
            return ys[-1]
        i = bisect.bisect_right(xs, x)
        x0, x1 = xs[i - 1], xs[i]
        return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - x0) / (x1 - x0)
    return np.interp(x, xs, ys)


def _tuple_of_floats(name: str, value) -> tuple[float, ...]:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"AircraftEnvelope.{name} must be finite, got {value!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class AircraftEnvelope:
    """Limits and aerodynamic summary of one aircraft (SI units, radians).

    The drag polar is ``C_D = cd0 + k_induced * C_L**2`` (``C_L`` of the whole
    aircraft, stability axes), which is what the JSBSim model implements below
    the stall. ``max_thrust_table_n`` is the full-throttle propeller thrust at
    the airspeeds ``thrust_table_airspeed_mps`` (sea level); the trim tables
    give throttle (0..1), pitch angle and angle of attack for level,
    wings-level, unaccelerated flight at ``trim_airspeed_mps``.
    """

    name: str
    mass_kg: float
    wing_area_m2: float
    wing_span_m: float
    mean_chord_m: float
    air_density_kgpm3: float
    cl_max: float
    cd0: float
    k_induced: float
    stall_speed_mps: float
    min_airspeed_mps: float
    max_airspeed_mps: float
    cruise_airspeed_mps: float
    max_bank_rad: float
    max_load_factor: float
    min_load_factor: float
    max_thrust_n: float
    max_climb_rate_mps: float
    max_sink_rate_mps: float
    max_sustained_bank_rad: float
    max_sustained_load_factor: float
    thrust_table_airspeed_mps: tuple[float, ...]
    max_thrust_table_n: tuple[float, ...]
    trim_airspeed_mps: tuple[float, ...]
    trim_throttle: tuple[float, ...]
    trim_pitch_rad: tuple[float, ...]
    trim_alpha_rad: tuple[float, ...]
    cl_alpha_per_rad: float = 5.61
    source: str = "analytic"

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name in ("name", "source"):
                continue
            v = getattr(self, f.name)
            if isinstance(v, (tuple, list, np.ndarray)):
                object.__setattr__(self, f.name, _tuple_of_floats(f.name, v))
            else:
                fv = float(v)
                if not math.isfinite(fv):
                    raise ValueError(f"AircraftEnvelope.{f.name} must be finite, got {v!r}")
                object.__setattr__(self, f.name, fv)
        for nm in ("mass_kg", "wing_area_m2", "wing_span_m", "mean_chord_m", "air_density_kgpm3",
                   "cl_max", "cd0", "k_induced", "stall_speed_mps", "min_airspeed_mps",
                   "max_airspeed_mps", "cruise_airspeed_mps", "max_bank_rad", "max_load_factor",
                   "max_thrust_n", "cl_alpha_per_rad"):
            if getattr(self, nm) <= 0.0:
                raise ValueError(f"AircraftEnvelope.{nm} must be > 0, got {getattr(self, nm)}")
        if not (self.stall_speed_mps <= self.min_airspeed_mps < self.cruise_airspeed_mps
                < self.max_airspeed_mps):
            raise ValueError(
                "AircraftEnvelope airspeeds must satisfy stall <= min < cruise < max, got "
                f"{self.stall_speed_mps}, {self.min_airspeed_mps}, {self.cruise_airspeed_mps}, "
                f"{self.max_airspeed_mps}")
        if not self.min_load_factor < 1.0 < self.max_load_factor:
            raise ValueError("AircraftEnvelope needs min_load_factor < 1 < max_load_factor, got "
                             f"{self.min_load_factor}, {self.max_load_factor}")
        if not 0.0 < self.max_bank_rad < math.pi / 2:
            raise ValueError(f"AircraftEnvelope.max_bank_rad must be in (0, pi/2), got {self.max_bank_rad}")
        for a, b in (("thrust_table_airspeed_mps", "max_thrust_table_n"),
                     ("trim_airspeed_mps", "trim_throttle"), ("trim_airspeed_mps", "trim_pitch_rad"),
                     ("trim_airspeed_mps", "trim_alpha_rad")):
            if len(getattr(self, a)) != len(getattr(self, b)) or len(getattr(self, a)) < 2:
                raise ValueError(f"AircraftEnvelope.{a} and .{b} must have equal length >= 2")
            if np.any(np.diff(getattr(self, a)) <= 0.0):
                raise ValueError(f"AircraftEnvelope.{a} must be strictly increasing")

    # ---- interpolated figures (vectorised, clamp at the table ends; a Python float
    # takes a pure-Python path, about 10x faster than np.interp, for per-step loops) ----
    def max_thrust_at(self, airspeed_mps):
        """Full-throttle thrust (N) at ``airspeed_mps`` (scalar or ``[P]``), linear interpolation."""
        return _interp(airspeed_mps, self.thrust_table_airspeed_mps, self.max_thrust_table_n)

    def trim_alpha_at(self, airspeed_mps):
        """Level-flight trim angle of attack (rad) at ``airspeed_mps``."""
        return _interp(airspeed_mps, self.trim_airspeed_mps, self.trim_alpha_rad)

    def trim_pitch_at(self, airspeed_mps):
        """Level-flight trim pitch angle (rad) at ``airspeed_mps``."""
        return _interp(airspeed_mps, self.trim_airspeed_mps, self.trim_pitch_rad)

    def trim_throttle_at(self, airspeed_mps):
        """Level-flight trim throttle (0..1) at ``airspeed_mps``."""
        return _interp(airspeed_mps, self.trim_airspeed_mps, self.trim_throttle)

    def alpha_for_load_factor(self, airspeed_mps, load_factor):
        """Angle of attack (rad) for load factor n at ``airspeed_mps``: the level trim
        alpha plus (n - 1) C_L,1g / C_L,alpha (linear lift curve below the stall)."""
        if isinstance(airspeed_mps, float) and isinstance(load_factor, float):
            q = 0.5 * self.air_density_kgpm3 * airspeed_mps * airspeed_mps
            cl_1g = self.mass_kg * GRAVITY_MPS2 / (q * self.wing_area_m2)
            return self.trim_alpha_at(airspeed_mps) + (load_factor - 1.0) * cl_1g / self.cl_alpha_per_rad
        v = np.asarray(airspeed_mps, dtype=np.float64)
        q = 0.5 * self.air_density_kgpm3 * v * v
        cl_1g = self.mass_kg * GRAVITY_MPS2 / (q * self.wing_area_m2)
        return self.trim_alpha_at(v) + (np.asarray(load_factor) - 1.0) * cl_1g / self.cl_alpha_per_rad

    def stall_load_factor_at(self, airspeed_mps):
        """Largest load factor the wing can produce at ``airspeed_mps`` (C_L = cl_max)."""
        v = airspeed_mps if isinstance(airspeed_mps, float) else np.asarray(airspeed_mps, dtype=np.float64)
        q = 0.5 * self.air_density_kgpm3 * v * v
        return self.cl_max * q * self.wing_area_m2 / (self.mass_kg * GRAVITY_MPS2)

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples become lists)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


#: The installed copy of each shipped envelope (``companion/envelopes/<name>.json``): a companion
#: installed from a wheel has no ``aircraft/`` folder beside it. ``skyweave envelope`` writes both;
#: tests/unit/test_envelope_packaged.py checks they are identical.
PACKAGED_ENVELOPE_DIR = Path(__file__).resolve().parent / "envelopes"


def packaged_envelope_path(name: str = "skyweave_uav") -> Path:
    """Path of the installed copy ``companion/envelopes/<name>.json``."""
    return PACKAGED_ENVELOPE_DIR / f"{name}.json"


def envelope_path(name: str = "skyweave_uav") -> Path:
    """Path of ``aircraft/<name>/envelope.json``, or of the installed copy when the checkout's
    ``aircraft/`` folder is absent (an installed companion) and ``$SKYWEAVE_AIRCRAFT_DIR`` is unset."""
    p = aircraft_dir() / name / "envelope.json"
    if not p.is_file() and not os.environ.get(AIRCRAFT_DIR_ENV) and packaged_envelope_path(name).is_file():
        return packaged_envelope_path(name)
    return p


def load_envelope(name: str = "skyweave_uav", path: str | os.PathLike | None = None) -> AircraftEnvelope:
    """Read ``aircraft/<name>/envelope.json`` (or ``path``) into an :class:`AircraftEnvelope`.

    Raises ``ValueError`` naming a missing or unknown field, ``FileNotFoundError``
    if the file does not exist.
    """
    p = Path(path) if path is not None else envelope_path(name)
    data = json.loads(p.read_text())
    names = {f.name for f in fields(AircraftEnvelope)}
    unknown = set(data) - names - {"comment", "measured"}
    if unknown:
        raise ValueError(f"{p}: unknown envelope fields {sorted(unknown)}")
    required = {f.name for f in fields(AircraftEnvelope) if f.default is MISSING}
    missing = required - set(data)
    if missing:
        raise ValueError(f"{p}: missing envelope fields {sorted(missing)}")
    return AircraftEnvelope(**{k: v for k, v in data.items() if k in names})


def save_envelope(env: AircraftEnvelope, path: str | os.PathLike, extra: dict | None = None) -> None:
    """Write ``env`` as JSON (``extra`` keys ``comment``/``measured`` are kept alongside)."""
    d = env.to_dict()
    if extra:
        for k in extra:
            if k not in ("comment", "measured"):
                raise ValueError(f"save_envelope: extra key {k!r} not allowed (comment, measured)")
        d.update(extra)
    Path(path).write_text(json.dumps(d, indent=2) + "\n")

