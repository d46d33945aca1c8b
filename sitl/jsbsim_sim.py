"""Thin wrapper around one ``jsbsim.FGFDMExec`` flying the Skyweave UAV.

* Aircraft files: the repository's ``aircraft/`` folder (``aircraft/<name>/<name>.xml``,
  engines and propellers in ``aircraft/engine/``), located from this file; the
  environment variable ``SKYWEAVE_AIRCRAFT_DIR`` overrides it.
* Quiet: ``JSBSIM_DEBUG=0`` is set (if unset) before the first ``FGFDMExec``.
* Rate: 120 Hz by default (``rate_hz``), fixed step.
* Frames: positions are reported in a local ENU frame about a geodetic origin
  (:class:`GeodeticOrigin`, default :data:`DEFAULT_ORIGIN`) via
  :mod:`companion.frames` (tangent plane); velocities in ENU and NED; attitude
  as MAVLink/JSBSim Euler angles (roll right-wing-down positive, pitch nose-up
  positive, yaw = NED heading from north, clockwise); body rates p, q, r in
  the body FRD frame.
* Start: a fixed-wing UAV cannot start at rest, so :meth:`JsbsimSim.reset` puts
  the aircraft in the air at the requested ENU position, track and airspeed and
  trims it there (JSBSim full trim: throttle, angle of attack, pitch trim, wings
  level) so that it flies straight and level (or at the requested flight-path
  angle). The paper's ground start (all UAVs at their initial points at t = 0)
  maps to this in-air start at the same points.
* Controls: :meth:`set_controls` sets normalised commands. Surface commands
  (aileron, elevator, rudder, each in [-1, 1]) are *added to* the trim commands
  found by :meth:`reset` (like an RC model's trim tabs: zero command = trimmed
  for the reset airspeed); throttle is absolute in [0, 1].

This module is a thin shell: no control law lives here (see :mod:`sitl.control`).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion import frames
from companion.constants import FT_TO_M, GRAVITY_MPS2
from companion.envelope import AIRCRAFT_DIR_ENV, aircraft_dir

#: Default simulation rate, Hz.
DEFAULT_RATE_HZ = 120.0

_LBF_TO_N = 4.4482216152605


@dataclass(frozen=True)
class GeodeticOrigin:
    """Geodetic origin of the local ENU frame (WGS-84 degrees, metres above the ellipsoid)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for nm in ("lat_deg", "lon_deg", "alt_m"):
            if not math.isfinite(float(getattr(self, nm))):
                raise ValueError(f"GeodeticOrigin.{nm} must be finite")
        if not -85.0 <= self.lat_deg <= 85.0:
            raise ValueError(f"GeodeticOrigin.lat_deg must be in [-85, 85], got {self.lat_deg}")


#: Default origin: the PX4 SITL default home (Zurich, 47.397742 N, 8.545594 E) at
#: 0 m altitude: JSBSim's terrain is flat at 0 m, and at 0 m the ISA density is the
#: 1.225 kg/m^3 the envelope figures use.
DEFAULT_ORIGIN = GeodeticOrigin(47.397742, 8.545594, 0.0)


@dataclass(frozen=True)
class InitialCondition:
    """In-air start: ENU position (m), paper track angle chi (rad, from east CCW), airspeed (m/s).

    ``flight_path_rad`` is the trimmed flight-path angle (0 = level).
    Use :meth:`from_heading` for a NED heading (from north, clockwise).
    """

    position_enu_m: tuple[float, float, float] = (0.0, 0.0, 100.0)
    track_rad: float = 0.0
    airspeed_mps: float = 25.0
    flight_path_rad: float = 0.0

    def __post_init__(self) -> None:
        p = np.asarray(self.position_enu_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"InitialCondition.position_enu_m must be 3 finite numbers, got {self.position_enu_m}")
        object.__setattr__(self, "position_enu_m", tuple(float(v) for v in p))
        for nm in ("track_rad", "airspeed_mps", "flight_path_rad"):
            if not math.isfinite(float(getattr(self, nm))):
                raise ValueError(f"InitialCondition.{nm} must be finite")
        if self.airspeed_mps <= 0.0:
            raise ValueError(f"InitialCondition.airspeed_mps must be > 0, got {self.airspeed_mps}")
        if abs(self.flight_path_rad) > math.radians(20.0):
            raise ValueError(f"InitialCondition.flight_path_rad must be within +-20 deg, got {self.flight_path_rad}")
        if p[2] < 10.0:
            raise ValueError(f"InitialCondition: start altitude (ENU z) must be >= 10 m, got {p[2]}")

    @classmethod
    def from_heading(cls, position_enu_m, heading_ned_rad: float, airspeed_mps: float,
                     flight_path_rad: float = 0.0) -> "InitialCondition":
        """Build from a NED heading (MAVLink yaw convention)."""
        return cls(tuple(position_enu_m), frames.heading_ned_to_track(heading_ned_rad),
                   airspeed_mps, flight_path_rad)


@dataclass(frozen=True)
class TrimResult:
    """What :meth:`JsbsimSim.reset` trimmed to (normalised commands and angles)."""

    throttle: float
    elevator_trim_norm: float
    aileron_trim_norm: float
    rudder_trim_norm: float
    alpha_rad: float
    pitch_rad: float


@dataclass(frozen=True)
class SimState:
    """Typed snapshot of the JSBSim state (SI units, radians).

    ``accel_body_mps2``: specific force at the CG in body FRD axes (what an IMU
    measures; level unaccelerated flight gives about [0, 0, -g]).
    ``load_factor``: n = L/(m g) as JSBSim's ``accelerations/Nz`` (1 in level flight).
    """

    time_s: float
    position_enu_m: np.ndarray
    lat_deg: float
    lon_deg: float
    alt_m: float
    velocity_enu_mps: np.ndarray
    velocity_ned_mps: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    body_rates_rps: np.ndarray
    airspeed_mps: float
    alpha_rad: float
    beta_rad: float
    accel_body_mps2: np.ndarray
    load_factor: float
    throttle: float
    thrust_n: float
    propeller_rpm: float

    @property
    def track_rad(self) -> float:
        """Paper track angle chi (from east, CCW) of the ground velocity."""
        return math.atan2(self.velocity_enu_mps[1], self.velocity_enu_mps[0])

    @property
    def flight_path_rad(self) -> float:
        """Flight-path angle gamma of the ground velocity (positive climbing)."""
        v = self.velocity_enu_mps
        return math.atan2(v[2], math.hypot(v[0], v[1]))


@contextlib.contextmanager
def _quiet_fds():
    """Silence the C++ trimmer's direct writes to stdout/stderr (fd level) for the block.

    JSBSim's trim prints diagnostics even with JSBSIM_DEBUG=0. This briefly points
    fds 1 and 2 at /dev/null, so other threads' output during a trim is lost too.
    """
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _ro(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    a.flags.writeable = False
    return a


class JsbsimSim:
    """One JSBSim aircraft. Create, :meth:`reset`, then :meth:`set_controls` / :meth:`step`."""

    def __init__(self, aircraft: str = "skyweave_uav", rate_hz: float = DEFAULT_RATE_HZ,
                 origin: GeodeticOrigin = DEFAULT_ORIGIN, aircraft_path: str | os.PathLike | None = None):
        rate = float(rate_hz)
        if not math.isfinite(rate) or not 10.0 <= rate <= 2000.0:
            raise ValueError(f"rate_hz must be in [10, 2000], got {rate_hz}")
        os.environ.setdefault("JSBSIM_DEBUG", "0")
        import jsbsim  # noqa: PLC0415  (import after JSBSIM_DEBUG is set)

        root = Path(aircraft_path) if aircraft_path is not None else aircraft_dir()
        if not (root / aircraft / f"{aircraft}.xml").is_file():
            raise ValueError(f"aircraft model not found: {root / aircraft / (aircraft + '.xml')} "
                             f"(set {AIRCRAFT_DIR_ENV} to override the aircraft folder)")
        self._jsbsim = jsbsim
        self.aircraft = aircraft
        self.origin = origin
        self.rate_hz = rate
        self.dt_s = 1.0 / rate
        self._root = root
        self._fdm = jsbsim.FGFDMExec(str(root))
        self._fdm.disable_output()
        if not self._fdm.load_model_with_paths(aircraft, str(root), str(root / "engine"),
                                               str(root / "systems")):
            raise ValueError(f"JSBSim could not load aircraft {aircraft!r} from {root}")
        self._fdm.set_dt(self.dt_s)
        self._run = self._fdm.run
        self._m_per_deg_lat, self._m_per_deg_lon = frames.geodetic_scale_m_per_deg(origin.lat_deg)
        # JSBSim looks a property path up by a linear search of each level's children
        # (up to ~12 us per read); cache the nodes once
        pm = self._fdm.get_property_manager()
        nodes = {}
        for name in (*_STATE_PROPERTIES, *_CONTROL_PROPERTIES):
            node = pm.get_node(name)
            if node is None:
                raise ValueError(f"JSBSim property {name!r} missing in aircraft {aircraft!r}")
            nodes[name] = node
        self._state_getters = tuple(nodes[n].get_double_value for n in _STATE_PROPERTIES)
        self._control_setters = tuple(nodes[n].set_double_value for n in _CONTROL_PROPERTIES)
        self._steps = 0
        self.trim: TrimResult | None = None
        self.initial: InitialCondition | None = None

    # ---- raw property access (thin) ----
    def get_property(self, name: str) -> float:
        """Raw JSBSim property value."""
        return float(self._fdm[name])

    def set_property(self, name: str, value: float) -> None:
        """Set a raw JSBSim property (``ValueError`` for non-finite values)."""
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"set_property({name!r}): value must be finite, got {value!r}")
        self._fdm[name] = v

    @property
    def fdm(self):
        """The underlying ``jsbsim.FGFDMExec`` (escape hatch)."""
        return self._fdm

    @property
    def time_s(self) -> float:
        """Simulation time since the last :meth:`reset`, s (steps x dt, exact)."""
        return self._steps * self.dt_s

    @property
    def steps(self) -> int:
        """Number of steps since the last :meth:`reset`."""
        return self._steps

    # ---- lifecycle ----
    def reset(self, initial: InitialCondition = InitialCondition()) -> SimState:
        """Start in the air at ``initial`` and trim; returns the trimmed state at t = 0.

        Raises ``ValueError`` when JSBSim cannot trim at the requested airspeed /
        flight-path angle (e.g. below the stall speed or above the maximum speed).
        """
        if not isinstance(initial, InitialCondition):
            raise ValueError(f"reset: initial must be an InitialCondition, got {type(initial).__name__}")
        trim = self.try_trim(initial)
        if trim is None:
            raise ValueError(f"JSBSim cannot trim {self.aircraft} at airspeed {initial.airspeed_mps} m/s, "
                             f"flight path {math.degrees(initial.flight_path_rad):.1f} deg")
        return self.state()

    def try_trim(self, initial: InitialCondition, bank_rad: float = 0.0) -> TrimResult | None:
        """Place the aircraft at ``initial`` and trim; ``None`` if JSBSim's trim fails.

        ``bank_rad == 0``: full trim (straight flight at the flight-path angle).
        Otherwise a steady coordinated level turn at that bank (JSBSim turn trim).
        On success the simulation is reset to t = 0 at the trimmed state (as
        :meth:`reset`); on failure the state is undefined until the next trim.
        """
        f = self._fdm
        bank = float(bank_rad)
        if not math.isfinite(bank) or abs(bank) >= math.radians(85.0):
            raise ValueError(f"try_trim: bank_rad must be finite and within +-85 deg, got {bank_rad!r}")
        lat, lon, alt = frames.enu_to_geodetic(np.asarray(initial.position_enu_m), self.origin.lat_deg,
                                               self.origin.lon_deg, self.origin.alt_m)
        f["ic/lat-geod-deg"] = lat
        f["ic/long-gc-deg"] = lon
        f["ic/h-sl-ft"] = alt / FT_TO_M
        f["ic/psi-true-deg"] = math.degrees(frames.track_to_heading_ned(initial.track_rad))
        f["ic/vt-fps"] = initial.airspeed_mps / FT_TO_M
        f["ic/gamma-deg"] = math.degrees(initial.flight_path_rad)
        f["ic/phi-deg"] = math.degrees(bank)
        f["ic/beta-deg"] = 0.0
        f["ic/p-rad_sec"] = 0.0
        f["ic/q-rad_sec"] = 0.0
        f["ic/r-rad_sec"] = 0.0
        for nm in ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
                   "fcs/pitch-trim-cmd-norm", "fcs/roll-trim-cmd-norm", "fcs/yaw-trim-cmd-norm"):
            f[nm] = 0.0
        f["fcs/throttle-cmd-norm"] = 0.5
        f["propulsion/set-running"] = -1
        if not f.run_ic():
            raise RuntimeError("JSBSim run_ic failed")
        f["propulsion/set-running"] = -1
        # spin the propeller up before trimming (trim needs a running engine)
        for _ in range(3):
            f.run()
        self.trim = None
        try:
            with _quiet_fds():
                f.do_trim(1 if bank == 0.0 else 5)
        except self._jsbsim.TrimFailureError:
            return None
        thr = float(f["fcs/throttle-cmd-norm"])
        if not 0.0 <= thr <= 1.0:
            return None
        # JSBSim's trimmer moves the aileron and rudder *commands* (and the pitch trim):
        # fold every surface command into its trim input so that a zero command = trimmed
        for cmd, trim in (("fcs/aileron-cmd-norm", "fcs/roll-trim-cmd-norm"),
                          ("fcs/elevator-cmd-norm", "fcs/pitch-trim-cmd-norm"),
                          ("fcs/rudder-cmd-norm", "fcs/yaw-trim-cmd-norm")):
            f[trim] = float(f[trim]) + float(f[cmd])
            f[cmd] = 0.0
        self.trim = TrimResult(
            throttle=thr,
            elevator_trim_norm=float(f["fcs/pitch-trim-cmd-norm"]),
            aileron_trim_norm=float(f["fcs/roll-trim-cmd-norm"]),
            rudder_trim_norm=float(f["fcs/yaw-trim-cmd-norm"]),
            alpha_rad=float(f["aero/alpha-rad"]), pitch_rad=float(f["attitude/theta-rad"]))
        self.initial = initial
        self._steps = 0
        return self.trim

    def set_controls(self, aileron: float | None = None, elevator: float | None = None,
                     rudder: float | None = None, throttle: float | None = None) -> None:
        """Set normalised commands (None keeps the current one); clipped to their ranges.

        aileron, elevator, rudder in [-1, 1] (added to the trim commands; signs as
        in the model: +aileron rolls right, +elevator pitches nose down, +rudder
        yaws nose left); throttle in [0, 1]. ``ValueError`` for NaN/inf.
        """
        for setter, prop, v, lo in zip(self._control_setters, _CONTROL_PROPERTIES,
                                       (aileron, elevator, rudder, throttle), (-1.0, -1.0, -1.0, 0.0)):
            if v is None:
                continue
            fv = float(v)
            if not math.isfinite(fv):
                raise ValueError(f"set_controls: {prop} must be finite, got {v!r}")
            setter(lo if fv < lo else 1.0 if fv > 1.0 else fv)

    def step(self, n: int = 1) -> SimState:
        """Advance ``n`` fixed steps of ``dt_s``; returns the state after the last one."""
        if int(n) != n or n < 1:
            raise ValueError(f"step: n must be a positive integer, got {n!r}")
        if self.trim is None:
            raise ValueError("step: call reset() first")
        run = self._fdm.run
        for _ in range(int(n)):
            run()
        self._steps += int(n)
        return self.state()

    def step_raw(self, n: int = 1) -> None:
        """Like :meth:`step` without building a state record (benchmarks)."""
        run = self._fdm.run
        for _ in range(int(n)):
            run()
        self._steps += int(n)

    def step_once(self) -> None:
        """One step of ``dt_s``, nothing else (the SITL's 120 Hz loop; :meth:`step_raw` without its loop)."""
        self._run()
        self._steps += 1

    def state(self) -> SimState:
        """Current state as a :class:`SimState` (reads cached property nodes: ~15 us)."""
        (lat, lon, alt, vn, ve, vd, ax, ay, az, p, q, r, phi, theta, psi, vt, alpha, beta, nz, thr, thrust,
         rpm) = [get() for get in self._state_getters]
        o = self.origin
        p_enu = np.array([(lon - o.lon_deg) * self._m_per_deg_lon, (lat - o.lat_deg) * self._m_per_deg_lat,
                          alt - o.alt_m])
        vn, ve, vd = vn * FT_TO_M, ve * FT_TO_M, vd * FT_TO_M
        v_ned = np.array([vn, ve, vd])
        v_enu = np.array([ve, vn, -vd])
        acc = np.array([ax * FT_TO_M, ay * FT_TO_M, az * FT_TO_M])
        rates = np.array([p, q, r])
        for arr in (p_enu, v_ned, v_enu, acc, rates):
            arr.flags.writeable = False
        return SimState(self._steps * self.dt_s, p_enu, lat, lon, alt, v_enu, v_ned, phi, theta, psi, rates,
                        vt * FT_TO_M, alpha, beta, acc, nz, thr, thrust * _LBF_TO_N, rpm)


#: JSBSim properties read by :meth:`JsbsimSim.state`, in its unpacking order.
_STATE_PROPERTIES = (
    "position/lat-geod-deg", "position/long-gc-deg", "position/h-sl-meters",
    "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
    "accelerations/a-pilot-x-ft_sec2", "accelerations/a-pilot-y-ft_sec2", "accelerations/a-pilot-z-ft_sec2",
    "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
    "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
    "velocities/vt-fps", "aero/alpha-rad", "aero/beta-rad", "accelerations/Nz",
    "fcs/throttle-cmd-norm", "propulsion/engine/thrust-lbs", "propulsion/engine/propeller-rpm",
)

#: Normalised command properties written by :meth:`JsbsimSim.set_controls`.
_CONTROL_PROPERTIES = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
                       "fcs/throttle-cmd-norm")


__all__ = ["DEFAULT_ORIGIN", "DEFAULT_RATE_HZ", "GRAVITY_MPS2", "GeodeticOrigin", "InitialCondition",
           "JsbsimSim", "SimState", "TrimResult"]
