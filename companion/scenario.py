"""Mission scenarios: frozen dataclasses and a strict TOML loader (``tomllib``).

A scenario file describes one mission of the in-process runner
(:mod:`sitl.mission.runner`): the formation (UAV starts, MUAV, ``r_f``,
``r_min``, ``r_s``, ``zeta``), the virtual leader's path, the obstacles, and the
options of every pipeline stage (sensing, fusion, VFEO, avoidance, path
following, dynamics). All vectors are ENU (m, m/s), times in s, angles in the
file in degrees (``*_deg``) and in the dataclasses in radians (``*_rad``).

Validation is strict: an unknown key, a missing required key, a wrong type, a
non-finite number or an impossible value (negative radius, duplicate UAV ids,
an obstacle appearing after the end of the mission, a MUAV that is not in the
formation, ...) raises ``ValueError`` naming the field (``"obstacle[1].radius_m"``).

Every problem raises ``ValueError`` ``"<field>: <problem>"``; the loaders
(:func:`load_scenario`, :func:`loads_scenario`, :func:`prepare_scenario`) raise it as
:class:`companion.usage.UsageError` so that the command line prints it as one line
``error: <field>: <problem>`` with exit status 2.

Top level and bounds
--------------------
``name`` (required; it names the run folder, so 1-64 characters of ``A-Z a-z 0-9 . _ -``, starting
with a letter or digit, no ``..``), ``description`` (optional, one line: what the scenario is for,
listed by ``skyweave scenarios``), ``duration_s`` (> 0, at most :data:`MAX_DURATION_S` = 1e5 s, a
whole number of ``dt_s``), ``dt_s`` (a whole number of 1/:data:`~companion.constants.PHYSICS_RATE_HZ`
= 1/120 s physics steps), ``seed``; at most :data:`MAX_UAVS` = 64 ``[[uav]]`` tables, ids 1..255
(MAVLink system ids), unique.

Leader path
-----------
The leader flies a sequence of segments, each with constant speed, turn rate
(positive = left, counter-clockwise seen from above) and climb rate, starting at
``leader.start_enu_m`` with track ``leader.track_deg`` (from east, CCW). The path
is integrated exactly (circular arcs) on a 0.1 s grid into a
:class:`companion.awpf.paths.LeaderPath`; the last segment is extended to the
end of the mission if the segments are shorter. ``leader.speed_reference`` (issue 15):
``"ground"`` (default) as above; ``"air"``: ``speed_mps`` is the AIRSPEED and the ground speed the
wind triangle's on the formation's wind estimate (:mod:`companion.guidance.air_leader`).

Formation altitude offsets
--------------------------
``formation.altitude_offsets_m`` (one per UAV, default all 0 = eq. 12, every VFT at
the leader's altitude) shifts each UAV's VFT vertically. A coplanar formation
cannot tell an obstacle above its plane from its mirror image below (range and
range rate are the same for both, at every instant and for any constant-velocity
motion): small offsets make the formation 3-D and the fix unambiguous.

Obstacles
---------
Constant-velocity points (eq. 17 without process noise): ``position_enu_m`` is
the position at ``appear_s``; the obstacle exists for ``appear_s <= t <
disappear_s`` (``disappear_s = inf`` allowed). ``radius_m`` is its physical
radius (the paper's grey spheres are not sized; we state ours in the file).

Geodetic origin (issue 12)
--------------------------
``[origin] lat_deg, lon_deg, alt_m`` (WGS-84 deg, m AMSL; default ``MISSION_ORIGIN``
= 47.397742, 8.545594, 0 m, the SITL autopilot's default): where ENU (0, 0, 0) is for
the whole mission. Each companion converts its autopilot's GLOBAL_POSITION_INT to ENU
about it (``companion.geodetic``), whatever that autopilot's own EKF origin is.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.awpf.paths import LeaderPath, arc_displacement_m
from companion.chi2 import chi2_ppf
from companion.constants import PHYSICS_RATE_HZ, VEL_LOOP_TAU_S
from companion.environment import EnvironmentSpec
from companion.fusion.models import FUSION_MODELS
from companion.failsafe import FailsafeSpec
from companion.faults import parse_link_impairments
from companion.geodetic import GeodeticOrigin
from companion.linkfaults import check_link_names
from companion.usage import UsageError

#: Shipped scenarios (``companion/scenarios/<name>.toml``).
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

#: Most UAVs in one mission, in a scenario file and for ``--uavs`` (each is two OS processes in the
#: SITL mission; a larger formation is refused at load).
MAX_UAVS: int = 64
#: UAV ids are MAVLink system ids: 1..255 (0 is the broadcast id).
MIN_UAV_ID: int = 1
MAX_UAV_ID: int = 255
#: Longest mission, s (27.8 h: longer than the aircraft's endurance; bounds every array and wait).
MAX_DURATION_S: float = 1e5
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")

SNR_MODELS = ("fixed", "radar")
ESTIMATORS = ("refined", "paper")
CONVENTIONS = ("physical", "paper")
ORIENTATIONS = ("paper", "heading")
PROJECTIONS = ("paper", "toward")
REACH_MODELS = ("auto", "instant", "envelope")
TRIGGERS = ("predictive", "paper")
VFEO_METHODS = ("fast", "paper")
VFEO_MODES = ("velocity", "vft")
DYNAMICS = ("paper", "fixedwing")
FOLLOWERS = ("policy", "deadbeat", "pd")
POLICY_BACKENDS = ("numpy", "torch")


# --------------------------------------------------------------------------- field checks
def _num(where: str, v: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
         allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: must be a number, got {v!r}")
    x = float(v)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise ValueError(f"{where}: must be finite, got {v!r}")
    if lo is not None and (x < lo or (lo_open and x <= lo)):
        raise ValueError(f"{where}: must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise ValueError(f"{where}: must be <= {hi}, got {x}")
    return x


def _int(where: str, v: Any, *, lo: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{where}: must be an integer, got {v!r}")
    if lo is not None and v < lo:
        raise ValueError(f"{where}: must be >= {lo}, got {v}")
    return int(v)


def _vec3(where: str, v: Any) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"{where}: must be a list of 3 numbers, got {v!r}")
    return tuple(_num(f"{where}[{i}]", x) for i, x in enumerate(v))  # type: ignore[return-value]


def _choice(where: str, v: Any, options: tuple[str, ...]) -> str:
    if v not in options:
        raise ValueError(f"{where}: must be one of {options}, got {v!r}")
    return str(v)


def _bool(where: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"{where}: must be true or false, got {v!r}")
    return v


def _table(where: str, d: Any, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: must be a table, got {type(d).__name__}")
    unknown = set(d) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    missing = set(required) - set(d)
    if missing:
        raise ValueError(f"{where}: missing required key(s) {sorted(missing)}")
    return d


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class UavSpec:
    """One UAV: id, start position/velocity (ENU) and half wing span (collision size, m)."""

    uav_id: int
    start_enu_m: tuple[float, float, float]
    start_vel_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half_span_m: float = 1.4478


@dataclass(frozen=True)
class LeaderSegment:
    """Turn rate / climb rate for ``duration_s`` (turn > 0: left, CCW) at horizontal speed ``speed_mps``,
    or, with ``speed_end_mps`` (None: constant), a speed ramping linearly from ``speed_mps`` to
    ``speed_end_mps`` over the segment (constant acceleration along the track)."""

    duration_s: float
    speed_mps: float
    turn_rate_rad_s: float = 0.0
    climb_rate_mps: float = 0.0
    speed_end_mps: float | None = None

    def speed_at(self, tau_s: float) -> float:
        """Horizontal speed ``tau_s`` s into the segment, m/s."""
        if self.speed_end_mps is None:
            return self.speed_mps
        f = min(max(tau_s / self.duration_s, 0.0), 1.0)
        return self.speed_mps + f * (self.speed_end_mps - self.speed_mps)


#: ``[leader] speed_reference``: what a segment's ``speed_mps`` is (issue 15)
LEADER_SPEED_REFERENCES: tuple[str, ...] = ("ground", "air")


@dataclass(frozen=True)
class LeaderSpec:
    """Virtual leader: start, initial track and the segment list (module docstring)."""

    start_enu_m: tuple[float, float, float]
    track_rad: float
    segments: tuple[LeaderSegment, ...]
    description: str = ""
    #: issue 15: "ground" (default): each segment's ``speed_mps`` is the ground speed (this path);
    #: "air": the airspeed, the ground speed being the wind triangle's on the formation's wind
    #: estimate (:mod:`companion.guidance.air_leader`, an integrated state, not this path)
    speed_reference: str = "ground"

    def path(self, duration_s: float, dt_s: float = 0.1):
        """Integrate the segments into a :class:`companion.awpf.paths.LeaderPath` of ``duration_s`` s."""

        n = int(round(duration_s / dt_s)) + 1
        t = np.arange(n) * dt_s
        ends = np.cumsum([s.duration_s for s in self.segments])
        seg = np.minimum(np.searchsorted(ends, t, side="right"), len(self.segments) - 1)
        starts = ends - np.array([s.duration_s for s in self.segments])
        pos = np.zeros((n, 3))
        vel = np.zeros((n, 3))
        p = np.array(self.start_enu_m, dtype=np.float64)
        chi = float(self.track_rad)
        pos[0] = p
        last = len(self.segments) - 1
        for k in range(n):
            s = self.segments[seg[k]]
            v0 = s.speed_at(t[k] - starts[seg[k]])
            vel[k] = (v0 * math.cos(chi), v0 * math.sin(chi), s.climb_rate_mps)
            if k == n - 1:
                break
            # one grid step, split at segment boundaries; each piece an exact arc (mean speed of the
            # piece for a speed ramp: exact on a straight segment)
            a, j = t[k], int(seg[k])
            while a < t[k] + dt_s - 1e-12:
                g = self.segments[j]
                b = t[k] + dt_s if j == last else min(t[k] + dt_s, float(ends[j]))
                h = b - a
                vm = 0.5 * (g.speed_at(a - starts[j]) + g.speed_at(b - starts[j]))
                w = g.turn_rate_rad_s
                dx, dy = arc_displacement_m(vm, chi, w, h)
                p = p + np.array([dx, dy, g.climb_rate_mps * h])
                chi += w * h
                a = b
                j = min(j + 1, last)
            pos[k + 1] = p
        return LeaderPath(dt_s=dt_s, pos_enu_m=pos, vel_enu_mps=vel)


@dataclass(frozen=True)
class ObstacleSpec:
    """Constant-velocity obstacle present for ``appear_s <= t < disappear_s``."""

    name: str
    position_enu_m: tuple[float, float, float]
    velocity_enu_mps: tuple[float, float, float]
    appear_s: float
    disappear_s: float
    radius_m: float

    def active(self, t_s: float) -> bool:
        return self.appear_s <= t_s < self.disappear_s

    def position_at(self, t_s) -> np.ndarray:
        """True position at ``t_s`` (also outside the presence window: the straight line), ``[..., 3]`` m."""
        t = np.asarray(t_s, dtype=np.float64)[..., None]
        return np.asarray(self.position_enu_m) + np.asarray(self.velocity_enu_mps) * (t - self.appear_s)


@dataclass(frozen=True)
class SensingSpec:
    """ISAC sensing options: SNR model (``fixed`` = Table 1's 20 dB, ``radar`` = radar equation of
    :class:`companion.isac.snr.RadarEquationSnr` with ``rcs_m2``), estimator, Doppler convention,
    the obstacle acceleration variance used by the eq. (17) prediction between reports, and the
    detection threshold: a report whose estimated per-RE SNR is below ``min_snr_db`` is dropped
    (no detection; -20 dB per RE is +17 dB after the 5120-RE coherent gain). A track without a
    fix for ``track_timeout_s`` is dropped (the obstacle is lost), and so is a track whose
    position uncertainty ``eps_P`` (eq. 56) exceeds ``track_max_eps_p_m`` or whose velocity
    uncertainty (root trace of the velocity covariance) exceeds ``track_max_sigma_v_mps``; a fix
    beyond those limits is not used (:mod:`companion.pipeline.track`)."""

    snr_model: str = "fixed"
    snr_db: float = 20.0
    rcs_m2: float = 1.0
    estimator: str = "refined"
    convention: str = "physical"
    period_s: float = 1.0
    accel_var_m2ps4: float = 1.0
    min_snr_db: float = -20.0
    track_timeout_s: float = 5.0
    track_max_eps_p_m: float = 100.0
    track_max_sigma_v_mps: float = 100.0
    #: ``"difference"`` (the paper's eq. 40-41: ranges/rates differenced against the MUAV) or
    #: ``"absolute"`` (each UAV's monostatic range and rate, :mod:`companion.fusion.absolute`)
    fusion_model: str = "difference"
    #: association of echoes to obstacles (issue 14): ``"truth-index"`` (each echo carries the
    #: world's obstacle index: an oracle) or ``"label-free"`` (the scene echo of every reflector,
    #: CFAR detection, friend gating, cross-sensor association and M-of-N tracks,
    #: :mod:`companion.pipeline.track_labelfree`; in-process runner only for now)
    labels: str = "truth-index"
    #: label-free scene echo: formation airframe RCS (m^2) and ground clutter (``clutter_cnr_db``
    #: total CNR per RE, dB; used only when ``clutter`` is true)
    airframe_rcs_m2: float = 0.5
    clutter: bool = False
    clutter_cnr_db: float = 20.0
    #: the radios' calibration (issue 14 item 4): each UAV's radar has a fixed range and range-rate
    #: bias, drawn once per mission from N(0, sigma^2) by the world (truth: :func:`sitl.scene.radio_biases`);
    #: the companion knows only the stated sigmas and adds sigma^2 to each report's variances
    #: (:func:`companion.pipeline.sense.sense`), so the fix's covariance stays consistent. 0: no bias
    range_bias_sigma_m: float = 0.0
    rate_bias_sigma_mps: float = 0.0
    #: issue 15: the sensor-position (navigation) error in the fusion, 1 sigma per axis, m
    #: (:func:`companion.pipeline.nav_cov.nav_sensor_cov_m2`): < 0 (default): from ``[environment]``,
    #: the per-UAV part of the GNSS error (0 with exact navigation); >= 0: this stated value (0: off)
    nav_sigma_m: float = -1.0


#: ``sensing.labels`` values.
LABEL_MODES: tuple[str, ...] = ("truth-index", "label-free")


@dataclass(frozen=True)
class AvoidanceSpec:
    """Online avoidance (eq. 61-62) and N-HSF (eq. 63) options (see :mod:`sitl.mission.runner`)."""

    enabled: bool = True
    gain_per_s: float = 1.0
    k1: float = 1.0
    k2: float = 1.0
    projection: str = "toward"
    trigger: str = "predictive"
    obstacle_feedforward: bool = True
    margin_sigma: float = 3.0
    max_margin_m: float = 5.0
    horizon_s: float = 2.0
    deconflict: bool = True
    #: ``instant`` (the command is flown at once: the paper's and the first predictive trigger's
    #: assumption), ``envelope`` (predict the path the aircraft can fly: response time, lateral
    #: acceleration from its bank and load-factor limits, dead time; companion.guidance.reach) or
    #: ``auto`` (``envelope`` for ``follower.dynamics = "fixedwing"``, else ``instant``).
    reach: str = "auto"
    response_s: float = 1.0
    #: dead time before the aircraft answers (s); 0 = one guidance cycle (``dt_s``)
    reach_delay_s: float = 0.0
    #: fixed clearance added to r_s in the trigger and the command (m): the autopilot's own tracking
    #: error of a velocity command (fixedwing.toml: 1.0 m, about the JSBSim mission's p95 following error)
    clearance_margin_m: float = 0.0


@dataclass(frozen=True)
class VfeoSpec:
    """VFEO (eq. 58-59): on/off, solver, how it acts (``velocity``: v2 of eq. 63; ``vft``: VFTs only)
    and when: ``gating="always"`` (the paper: whenever eps_P(k+1) > zeta) or ``"threat"`` (only while
    the estimated obstacle closes on the leader and its predicted closest approach to the leader
    is within ``r_f + r_s + threat_margin_m``: sensing accuracy is bought only when avoidance
    may need it).

    ``confidence`` (0: the paper's rule ``eps_P(k+1) > zeta``): VFEO also runs when a single fix
    with the predicted ``eps_P`` would fall within ``zeta`` with probability below ``confidence``
    (isotropic Gaussian error: ``eps_P > zeta sqrt(3 / chi2_3^-1(confidence))``, e.g. 0.69 zeta at
    0.9). ``eps_P = zeta`` itself only gives ``P(chi2_3 < 3) = 61 %``.

    ``reject_worse`` (Skyweave default; ``false`` is the paper's rule): a VFEO optimum whose own
    eps_P(k+1) is not below the uniform formation's is not flown (the nominal VFTs are kept and the
    plan is logged as rejected). It happens when the optimum is out of the UAVs' reach within one
    period (fixed-wing speed band): in the JSBSim mission two UAVs were sent 60 m off for 15 s
    for an eps_P of 15-34 m against 0.56-0.74 m uniform."""

    enabled: bool = True
    method: str = "fast"
    mode: str = "velocity"
    gating: str = "threat"
    threat_margin_m: float = 20.0
    confidence: float = 0.0
    reject_worse: bool = True

    def trigger_threshold_m(self, zeta_m: float) -> float:
        """The eps_P(k+1) above which VFEO runs (``zeta_m`` for ``confidence = 0``), m."""
        if self.confidence <= 0.0:
            return float(zeta_m)
        return float(zeta_m * math.sqrt(3.0 / chi2_ppf(self.confidence, 3)))


@dataclass(frozen=True)
class FollowerSpec:
    """Path following: ``policy`` (shipped AWPF actor ``policy_name`` or ``actor_file``) or
    ``deadbeat`` (analytic ``(u_ie(k+1) - u)/dt``, the test stand-in) and the dynamics.

    ``track_frame``: the policy is evaluated in a horizontal frame rotated about the formation
    centre so that the leader's track is ``track_frame_deg`` (the AWPF training paths head
    radially outward from near [100, 100], i.e. about 45 deg); the command is rotated back. Exact
    for the isotropic (windless) kinematics; it lets a policy trained on outward headings fly
    every heading of a closed circuit.

    ``speed_frame_mps`` (0: off): the policy is also evaluated in a frame moving along the leader's
    track so that the leader's horizontal speed appears to be ``speed_frame_mps`` (the training
    paths fly 12-20 m/s; the paper scenario's leader slows to the obstacle's 4.55 m/s): UAV and
    leader velocities get the same ``c = (speed_frame_mps - |v_l,h|) t_hat`` added and the command
    ``c`` subtracted. Exact (Galilean) for the ``paper`` kinematics below the speed limit; not for
    fixed-wing dynamics (airspeed is not frame-invariant).

    ``backend``: how a shipped policy is evaluated: ``"numpy"`` (default; its ``.npz`` export,
    :mod:`companion.awpf.numpy_actor`, no torch import: 2.4 s less start-up CPU per companion
    process, equal to the torch actor within 1e-5 m/s) or ``"torch"`` (the ``.pt`` file)."""

    kind: str = "policy"
    policy_name: str = "paper"
    actor_file: str = ""
    backend: str = "numpy"
    dynamics: str = "paper"
    track_frame: bool = True
    track_frame_deg: float = 45.0
    speed_frame_mps: float = 0.0
    #: the companion's velocity loop time constant (s; :mod:`companion.pipeline.actuate`, the JSBSim
    #: missions' companions only: the in-process vehicle and the AWPF training keep
    #: ``companion.constants.VEL_LOOP_TAU_S`` = 1 s). Issue 15 session 8: ``sitl/gust_probe.py``.
    velocity_loop_tau_s: float = VEL_LOOP_TAU_S


#: default mission origin (issue 12): PX4 / ArduPilot SITL's Zurich field, 0 m AMSL (= sitl.autopilot --origin)
MISSION_ORIGIN = GeodeticOrigin(47.397742, 8.545594, 0.0)


def _origin(d: Any) -> GeodeticOrigin:
    o = _table("origin", d, {"lat_deg", "lon_deg", "alt_m"}, {"lat_deg", "lon_deg"})
    return GeodeticOrigin(_num("origin.lat_deg", o["lat_deg"], lo=-90.0, hi=90.0),
                          _num("origin.lon_deg", o["lon_deg"], lo=-180.0, hi=180.0),
                          _num("origin.alt_m", o.get("alt_m", 0.0), lo=-1000.0, hi=10000.0))


@dataclass(frozen=True)
class Scenario:
    """A whole mission (module docstring)."""

    name: str
    duration_s: float
    dt_s: float
    seed: int
    radius_m: float
    r_min_m: float
    r_s_m: float
    zeta_m: float
    max_speed_mps: float
    muav_id: int
    orientation: str
    uavs: tuple[UavSpec, ...]
    leader: LeaderSpec
    obstacles: tuple[ObstacleSpec, ...] = ()
    sensing: SensingSpec = field(default_factory=SensingSpec)
    avoidance: AvoidanceSpec = field(default_factory=AvoidanceSpec)
    vfeo: VfeoSpec = field(default_factory=VfeoSpec)
    follower: FollowerSpec = field(default_factory=FollowerSpec)
    description: str = ""
    altitude_offsets_m: tuple[float, ...] = ()
    #: issue 8: link impairments ``((name, LinkImpairment), ...)`` (``[links]``, companion.linkfaults)
    links: tuple = ()
    #: issue 8: failsafe timeouts (``[failsafe]``, companion.failsafe.FailsafeSpec)
    failsafe: FailsafeSpec = field(default_factory=FailsafeSpec)
    #: issue 12: the mission-wide geodetic origin (``[origin] lat_deg, lon_deg, alt_m``: WGS-84 deg,
    #: m AMSL), where ENU (0, 0, 0) is; every companion builds its ENU state from GLOBAL_POSITION_INT
    #: relative to it. Default: MISSION_ORIGIN (the SITL autopilot's default origin).
    origin: GeodeticOrigin = field(default_factory=lambda: MISSION_ORIGIN)
    #: issue 15: weather and navigation errors (``[environment]``, companion.environment; default calm, exact)
    environment: EnvironmentSpec = field(default_factory=EnvironmentSpec)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def link_impairments(self) -> dict:
        """``{link name: companion.faults.LinkImpairment}`` of ``[links]``."""
        return dict(self.links)

    @property
    def uav_ids(self) -> tuple[int, ...]:
        return tuple(u.uav_id for u in self.uavs)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    def replace(self, **changes) -> "Scenario":
        """A copy with top-level fields changed (validated again)."""
        return replace(self, **changes)


def check_name(name: Any, where: str = "name") -> str:
    """A scenario name is used as a folder name (``out/mission/<name>-<time>``): 1 to 64 characters of
    ``[A-Za-z0-9._-]``, starting with a letter or digit, no ``..`` (no path separators, no escape)."""
    if not isinstance(name, str) or not _NAME_RE.match(name) or ".." in name:
        raise ValueError(f"{where}: {name!r} is not a valid scenario name (1-64 characters of A-Z a-z 0-9 . _ -, "
                         "starting with a letter or digit, no '..' or path separators)")
    return name


def physics_steps(dt_s: float, where: str = "dt_s") -> int:
    """The whole number of physics steps (1/:data:`PHYSICS_RATE_HZ` s) in ``dt_s`` s; a period that
    is not a whole number of steps raises naming the nearest valid periods (``--dt 0.04`` would fly
    4.8 steps per cycle: the autopilot rounds, and mission time and physics time drift apart)."""
    n = float(dt_s) * PHYSICS_RATE_HZ
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        lo, hi = max(math.floor(n), 1), math.floor(n) + 1
        near = " or ".join(f"{k / PHYSICS_RATE_HZ:.6g} s ({k} step{'s' if k > 1 else ''})" for k in sorted({lo, hi}))
        raise ValueError(f"{where}: {float(dt_s):g} s is not a whole number of physics steps "
                         f"(1/{PHYSICS_RATE_HZ:g} s); nearest valid: {near}")
    return int(round(n))


def validate(s: Scenario) -> None:
    """Cross-field checks of a :class:`Scenario` (``ValueError`` ``"<field>: <problem>"``)."""
    check_name(s.name)
    if not isinstance(s.description, str):
        raise ValueError("description: must be a string")
    _num("duration_s", s.duration_s, lo=0.0, lo_open=True, hi=MAX_DURATION_S)
    _num("dt_s", s.dt_s, lo=0.0, lo_open=True)
    physics_steps(s.dt_s)
    if len(s.uavs) > MAX_UAVS:
        raise ValueError(f"uav: {len(s.uavs)} UAVs exceed the cap of {MAX_UAVS} (MAX_UAVS: each is two OS "
                         "processes in the SITL mission)")
    if s.dt_s > s.duration_s:
        raise ValueError(f"dt_s: {s.dt_s} s must not exceed duration_s ({s.duration_s} s)")
    if abs(s.duration_s / s.dt_s - round(s.duration_s / s.dt_s)) > 1e-9:
        raise ValueError(f"duration_s: {s.duration_s} s must be a whole number of dt_s ({s.dt_s} s)")
    _int("seed", s.seed, lo=0)
    _num("formation.radius_m", s.radius_m, lo=0.0, lo_open=True)
    _num("formation.r_min_m", s.r_min_m, lo=0.0)
    _num("formation.r_s_m", s.r_s_m, lo=0.0, lo_open=True)
    _num("formation.zeta_m", s.zeta_m, lo=0.0, lo_open=True)
    _num("formation.max_speed_mps", s.max_speed_mps, lo=0.0, lo_open=True)
    _choice("formation.orientation", s.orientation, ORIENTATIONS)
    if s.altitude_offsets_m and len(s.altitude_offsets_m) != len(s.uavs):
        raise ValueError(f"formation.altitude_offsets_m: must have one value per UAV ({len(s.uavs)}), "
                         f"got {len(s.altitude_offsets_m)}")
    for i, z in enumerate(s.altitude_offsets_m):
        _num(f"formation.altitude_offsets_m[{i}]", z, lo=-s.radius_m, hi=s.radius_m)
    if len(s.uavs) < 1:
        raise ValueError("uav: at least one UAV is required")
    ids = [u.uav_id for u in s.uavs]
    for i, u in enumerate(s.uavs):
        _int(f"uav[{i}].id", u.uav_id, lo=MIN_UAV_ID)
        if u.uav_id > MAX_UAV_ID:
            raise ValueError(f"uav[{i}].id: must be <= {MAX_UAV_ID} (a MAVLink system id), got {u.uav_id}")
    if len(set(ids)) != len(ids):
        raise ValueError(f"uav.id: ids must be unique, got duplicate(s) in {ids}")
    if s.muav_id not in ids:
        raise ValueError(f"formation.muav_id: {s.muav_id} is not one of the UAV ids {ids}")
    if s.r_min_m >= 2.0 * s.radius_m:
        raise ValueError(f"formation.r_min_m: {s.r_min_m} must be below the formation diameter 2 radius_m")
    if len(ids) > 1 and 2 * s.radius_m * math.sin(math.pi / len(ids)) < s.r_min_m:
        raise ValueError(f"formation.r_min_m: {len(ids)} UAVs on a circle of radius_m {s.radius_m} cannot keep r_min_m {s.r_min_m}")
    for i, u in enumerate(s.uavs):
        _vec3(f"uav[{i}].start_enu_m", list(u.start_enu_m))
        _vec3(f"uav[{i}].start_vel_enu_mps", list(u.start_vel_enu_mps))
        _num(f"uav[{i}].half_span_m", u.half_span_m, lo=0.0, lo_open=True)
        if np.linalg.norm(u.start_vel_enu_mps) > s.max_speed_mps + 1e-9:
            raise ValueError(f"uav[{i}].start_vel_enu_mps: exceeds max_speed_mps {s.max_speed_mps}")
    starts = np.array([u.start_enu_m for u in s.uavs])
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            if np.linalg.norm(starts[i] - starts[j]) < 1e-6:
                raise ValueError(f"uav[{j}].start_enu_m: uav[{i}] and uav[{j}] start at the same position")
    L = s.leader
    _vec3("leader.start_enu_m", list(L.start_enu_m))
    _num("leader.track_deg", L.track_rad)
    if L.speed_reference not in LEADER_SPEED_REFERENCES:
        raise ValueError(f"leader.speed_reference: must be one of {LEADER_SPEED_REFERENCES}, got {L.speed_reference!r}")
    if len(L.segments) < 1:
        raise ValueError("leader.segment: at least one segment is required")
    for i, g in enumerate(L.segments):
        _num(f"leader.segment[{i}].duration_s", g.duration_s, lo=0.0, lo_open=True)
        _num(f"leader.segment[{i}].speed_mps", g.speed_mps, lo=0.0, lo_open=True, hi=s.max_speed_mps)
        _num(f"leader.segment[{i}].turn_rate_deg_s", g.turn_rate_rad_s)
        _num(f"leader.segment[{i}].climb_rate_mps", g.climb_rate_mps)
        if g.speed_end_mps is not None:
            _num(f"leader.segment[{i}].speed_end_mps", g.speed_end_mps, lo=0.0, lo_open=True, hi=s.max_speed_mps)
        if abs(g.climb_rate_mps) >= min(g.speed_mps, g.speed_mps if g.speed_end_mps is None else g.speed_end_mps):
            raise ValueError(f"leader.segment[{i}].climb_rate_mps: must be below speed_mps (and speed_end_mps)")
    names = [o.name for o in s.obstacles]
    if len(set(names)) != len(names):
        raise ValueError(f"obstacle.name: names must be unique, got {names}")
    for i, o in enumerate(s.obstacles):
        if not o.name:
            raise ValueError(f"obstacle[{i}].name: must be a non-empty string")
        _vec3(f"obstacle[{i}].position_enu_m", list(o.position_enu_m))
        _vec3(f"obstacle[{i}].velocity_enu_mps", list(o.velocity_enu_mps))
        _num(f"obstacle[{i}].appear_s", o.appear_s, lo=0.0)
        _num(f"obstacle[{i}].disappear_s", o.disappear_s, allow_inf=True)
        _num(f"obstacle[{i}].radius_m", o.radius_m, lo=0.0, lo_open=True)
        if o.appear_s >= s.duration_s:
            raise ValueError(f"obstacle[{i}].appear_s: {o.appear_s} s is not before the end of the mission "
                             f"({s.duration_s} s)")
        if o.disappear_s <= o.appear_s:
            raise ValueError(f"obstacle[{i}].disappear_s: {o.disappear_s} s must be after appear_s ({o.appear_s})")
        if o.radius_m >= s.r_s_m:
            raise ValueError(f"obstacle[{i}].radius_m: {o.radius_m} must be below r_s_m ({s.r_s_m}): "
                             "the safety sphere must contain the obstacle")
    se = s.sensing
    _choice("sensing.snr_model", se.snr_model, SNR_MODELS)
    _num("sensing.snr_db", se.snr_db, lo=-60.0, hi=150.0)
    _num("sensing.rcs_m2", se.rcs_m2, lo=0.0, lo_open=True)
    _choice("sensing.estimator", se.estimator, ESTIMATORS)
    _choice("sensing.convention", se.convention, CONVENTIONS)
    _num("sensing.period_s", se.period_s, lo=0.0, lo_open=True)
    _num("sensing.accel_var_m2ps4", se.accel_var_m2ps4, lo=0.0)
    _num("sensing.min_snr_db", se.min_snr_db, lo=-60.0, hi=150.0)
    _num("sensing.track_timeout_s", se.track_timeout_s, lo=0.0, lo_open=True)
    _num("sensing.track_max_eps_p_m", se.track_max_eps_p_m, lo=0.0, hi=1e3, lo_open=True)
    _num("sensing.track_max_sigma_v_mps", se.track_max_sigma_v_mps, lo=0.0, hi=1e3, lo_open=True)
    _choice("sensing.fusion_model", se.fusion_model, FUSION_MODELS)
    _choice("sensing.labels", se.labels, LABEL_MODES)
    _num("sensing.airframe_rcs_m2", se.airframe_rcs_m2, lo=0.0, hi=1e3, lo_open=True)
    _bool("sensing.clutter", se.clutter)
    _num("sensing.clutter_cnr_db", se.clutter_cnr_db, lo=-60.0, hi=150.0)
    _num("sensing.range_bias_sigma_m", se.range_bias_sigma_m, lo=0.0, hi=100.0)
    _num("sensing.rate_bias_sigma_mps", se.rate_bias_sigma_mps, lo=0.0, hi=100.0)
    _num("sensing.nav_sigma_m", se.nav_sigma_m, lo=-1.0, hi=100.0)
    if se.labels == "label-free" and (se.range_bias_sigma_m > 0 or se.rate_bias_sigma_mps > 0):
        raise ValueError("sensing.range_bias_sigma_m: radio biases are modelled for labels = 'truth-index' only "
                         "(the label-free scene echo does not apply them yet)")
    _num("avoidance.max_margin_m", s.avoidance.max_margin_m, lo=0.0)
    _num("avoidance.horizon_s", s.avoidance.horizon_s, lo=0.0, lo_open=True)
    _bool("avoidance.deconflict", s.avoidance.deconflict)
    av = s.avoidance
    _bool("avoidance.enabled", av.enabled)
    _num("avoidance.gain_per_s", av.gain_per_s, lo=0.0)
    _num("avoidance.k1", av.k1, lo=0.0)
    _num("avoidance.k2", av.k2, lo=0.0)
    _choice("avoidance.projection", av.projection, PROJECTIONS)
    _choice("avoidance.trigger", av.trigger, TRIGGERS)
    _bool("avoidance.obstacle_feedforward", av.obstacle_feedforward)
    _num("avoidance.margin_sigma", av.margin_sigma, lo=0.0)
    _choice("avoidance.reach", av.reach, REACH_MODELS)
    _num("avoidance.response_s", av.response_s, lo=0.0, hi=60.0, lo_open=True)
    _num("avoidance.reach_delay_s", av.reach_delay_s, lo=0.0, hi=10.0)
    _num("avoidance.clearance_margin_m", av.clearance_margin_m, lo=0.0, hi=100.0)
    _bool("vfeo.enabled", s.vfeo.enabled)
    _choice("vfeo.method", s.vfeo.method, VFEO_METHODS)
    _choice("vfeo.mode", s.vfeo.mode, VFEO_MODES)
    _choice("vfeo.gating", s.vfeo.gating, ("always", "threat"))
    _num("vfeo.threat_margin_m", s.vfeo.threat_margin_m, lo=0.0)
    _num("vfeo.confidence", s.vfeo.confidence, lo=0.0, hi=0.999)
    fo = s.follower
    _choice("follower.kind", fo.kind, FOLLOWERS)
    _choice("follower.dynamics", fo.dynamics, DYNAMICS)
    _choice("follower.backend", fo.backend, POLICY_BACKENDS)
    _bool("vfeo.reject_worse", s.vfeo.reject_worse)
    _bool("follower.track_frame", fo.track_frame)
    _num("follower.track_frame_deg", fo.track_frame_deg, lo=-360.0, hi=360.0)
    _num("follower.speed_frame_mps", fo.speed_frame_mps, lo=0.0, hi=s.max_speed_mps)
    _num("follower.velocity_loop_tau_s", fo.velocity_loop_tau_s, lo=0.05, hi=10.0)
    if fo.speed_frame_mps > 0 and fo.dynamics != "paper":
        raise ValueError("follower.speed_frame_mps: only valid with follower.dynamics 'paper' (Galilean frame)")
    if not isinstance(fo.policy_name, str) or not isinstance(fo.actor_file, str):
        raise ValueError("follower.policy_name: policy_name and actor_file must be strings")
    if fo.dynamics == "fixedwing" and s.dt_s > se.period_s:
        raise ValueError("dt_s: must not exceed sensing.period_s with follower.dynamics 'fixedwing'")
    ratio = se.period_s / s.dt_s
    if abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(f"sensing.period_s: {se.period_s} s must be a whole number of dt_s ({s.dt_s})")

    check_link_names(dict(s.links))
    if not isinstance(s.failsafe, FailsafeSpec):
        raise ValueError("failsafe: must be a FailsafeSpec")


# --------------------------------------------------------------------------- loading
_TOP = {"name", "description", "duration_s", "dt_s", "seed", "formation", "uav", "leader", "obstacle",
        "sensing", "avoidance", "vfeo", "follower", "links", "failsafe", "origin", "environment"}
_FORMATION = {"radius_m", "r_min_m", "r_s_m", "zeta_m", "max_speed_mps", "muav_id", "orientation",
              "altitude_offsets_m"}


def scenario_from_dict(d: dict) -> Scenario:
    """Build and validate a :class:`Scenario` from the parsed TOML tables (see the shipped files)."""
    d = _table("scenario", d, _TOP, {"name", "duration_s", "dt_s", "formation", "uav", "leader"})
    f = _table("formation", d["formation"], _FORMATION, {"radius_m", "r_min_m", "r_s_m", "zeta_m", "muav_id"})
    uavs_raw = d["uav"]
    if not isinstance(uavs_raw, list):
        raise ValueError("uav: must be an array of tables ([[uav]])")
    if len(uavs_raw) > MAX_UAVS:
        raise ValueError(f"uav: {len(uavs_raw)} UAVs exceed the cap of {MAX_UAVS} (MAX_UAVS)")
    uavs = []
    for i, u in enumerate(uavs_raw):
        u = _table(f"uav[{i}]", u, {"id", "start_enu_m", "start_vel_enu_mps", "half_span_m"}, {"id", "start_enu_m"})
        uavs.append(UavSpec(uav_id=_int(f"uav[{i}].id", u["id"]),
                            start_enu_m=_vec3(f"uav[{i}].start_enu_m", u["start_enu_m"]),
                            start_vel_enu_mps=_vec3(f"uav[{i}].start_vel_enu_mps",
                                                    u.get("start_vel_enu_mps", [0.0, 0.0, 0.0])),
                            half_span_m=_num(f"uav[{i}].half_span_m", u.get("half_span_m", 1.4478))))
    L = _table("leader", d["leader"], {"start_enu_m", "track_deg", "segment", "description", "speed_reference"},
               {"start_enu_m", "track_deg", "segment"})
    if not isinstance(L["segment"], list):
        raise ValueError("leader.segment: must be an array of tables ([[leader.segment]])")
    segs = []
    for i, g in enumerate(L["segment"]):
        g = _table(f"leader.segment[{i}]", g, {"duration_s", "speed_mps", "turn_rate_deg_s", "climb_rate_mps",
                                               "speed_end_mps"}, {"duration_s", "speed_mps"})
        segs.append(LeaderSegment(duration_s=_num(f"leader.segment[{i}].duration_s", g["duration_s"]),
                                  speed_mps=_num(f"leader.segment[{i}].speed_mps", g["speed_mps"]),
                                  turn_rate_rad_s=math.radians(_num(f"leader.segment[{i}].turn_rate_deg_s",
                                                                    g.get("turn_rate_deg_s", 0.0))),
                                  climb_rate_mps=_num(f"leader.segment[{i}].climb_rate_mps",
                                                      g.get("climb_rate_mps", 0.0)),
                                  speed_end_mps=(None if "speed_end_mps" not in g else
                                                 _num(f"leader.segment[{i}].speed_end_mps", g["speed_end_mps"]))))
    leader = LeaderSpec(start_enu_m=_vec3("leader.start_enu_m", L["start_enu_m"]),
                        track_rad=math.radians(_num("leader.track_deg", L["track_deg"])),
                        segments=tuple(segs), description=str(L.get("description", "")),
                        speed_reference=L.get("speed_reference", "ground"))
    obstacles = []
    obs_raw = d.get("obstacle", [])
    if not isinstance(obs_raw, list):
        raise ValueError("obstacle: must be an array of tables ([[obstacle]])")
    for i, o in enumerate(obs_raw):
        o = _table(f"obstacle[{i}]", o, {"name", "position_enu_m", "velocity_enu_mps", "appear_s", "disappear_s",
                                         "radius_m"}, {"name", "position_enu_m", "velocity_enu_mps", "appear_s",
                                                       "radius_m"})
        if not isinstance(o["name"], str):
            raise ValueError(f"obstacle[{i}].name: must be a string")
        obstacles.append(ObstacleSpec(name=o["name"], position_enu_m=_vec3(f"obstacle[{i}].position_enu_m",
                                                                           o["position_enu_m"]),
                                      velocity_enu_mps=_vec3(f"obstacle[{i}].velocity_enu_mps", o["velocity_enu_mps"]),
                                      appear_s=_num(f"obstacle[{i}].appear_s", o["appear_s"]),
                                      disappear_s=_num(f"obstacle[{i}].disappear_s", o.get("disappear_s", math.inf),
                                                       allow_inf=True),
                                      radius_m=_num(f"obstacle[{i}].radius_m", o["radius_m"])))

    def sub(name, cls, keys_map=None):
        raw = d.get(name, {})
        allowed = {fl for fl in cls.__dataclass_fields__}
        raw = _table(name, raw, allowed)
        return cls(**raw)

    if not isinstance(d.get("description", ""), str):
        raise ValueError("description: must be a string (one line, shown by `skyweave scenarios`)")
    return Scenario(name=check_name(d["name"]), description=d.get("description", ""),
                    duration_s=_num("duration_s", d["duration_s"]), dt_s=_num("dt_s", d["dt_s"]),
                    seed=_int("seed", d.get("seed", 0), lo=0),
                    radius_m=_num("formation.radius_m", f["radius_m"]), r_min_m=_num("formation.r_min_m", f["r_min_m"]),
                    r_s_m=_num("formation.r_s_m", f["r_s_m"]), zeta_m=_num("formation.zeta_m", f["zeta_m"]),
                    max_speed_mps=_num("formation.max_speed_mps", f.get("max_speed_mps", 78.0)),
                    muav_id=_int("formation.muav_id", f["muav_id"]),
                    orientation=f.get("orientation", "paper"), uavs=tuple(uavs), leader=leader,
                    altitude_offsets_m=_offsets(f.get("altitude_offsets_m", [])),
                    obstacles=tuple(obstacles), sensing=sub("sensing", SensingSpec),
                    avoidance=sub("avoidance", AvoidanceSpec), vfeo=sub("vfeo", VfeoSpec),
                    follower=sub("follower", FollowerSpec),
                    links=tuple(sorted(parse_link_impairments(d.get("links", {})).items())),
                    failsafe=FailsafeSpec.from_dict(d.get("failsafe", {})),
                    origin=_origin(d["origin"]) if "origin" in d else MISSION_ORIGIN,
                    environment=EnvironmentSpec.from_dict(d.get("environment", {})))


def _offsets(v) -> tuple[float, ...]:
    if not isinstance(v, list):
        raise ValueError(f"formation.altitude_offsets_m: must be a list of numbers, got {v!r}")
    return tuple(_num(f"formation.altitude_offsets_m[{i}]", x) for i, x in enumerate(v))


def shipped_scenarios() -> list[tuple[str, str]]:
    """``[(name, description), ...]`` of the shipped scenarios (``companion/scenarios/*.toml``), by name."""
    out = []
    for p in sorted(SCENARIO_DIR.glob("*.toml")):
        try:
            out.append((p.stem, load_scenario(p).description))
        except ValueError as exc:           # a broken shipped file is listed, not hidden
            out.append((p.stem, f"(does not load: {exc})"))
    return out


def _as_usage(exc: ValueError, default_field: str = "scenario") -> UsageError:
    return UsageError.from_value_error(exc, default_field)


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario TOML file, or a shipped one by name (``"paper"`` -> ``companion/scenarios/paper.toml``).
    Every problem raises :class:`companion.usage.UsageError` (a ``ValueError``) ``"<field>: <problem>"``."""
    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        p = SCENARIO_DIR / f"{path_or_name}.toml"
    if not p.is_file():
        shipped = ", ".join(q.stem for q in sorted(SCENARIO_DIR.glob("*.toml")))
        raise UsageError("scenario", f"{str(path_or_name)!r} not found (shipped: {shipped}; or a TOML file path; "
                                     "`skyweave scenarios` lists them)")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError("scenario", f"cannot read {p}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError("scenario", f"{p} is not valid TOML: {exc}") from None
    try:
        return scenario_from_dict(data)
    except ValueError as exc:
        raise _as_usage(exc) from None


def loads_scenario(text: str) -> Scenario:
    """Parse a scenario from TOML text (:class:`companion.usage.UsageError` on any problem)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError("scenario", f"text is not valid TOML: {exc}") from None
    try:
        return scenario_from_dict(data)
    except ValueError as exc:
        raise _as_usage(exc) from None


def _check_flags(args) -> None:
    """The command-line overrides, named by their flag (``--duration: must be > 0 s, got -5``)."""
    for flag, attr in (("--duration", "duration"), ("--dt", "dt")):
        v = getattr(args, attr, None)
        if v is None:
            continue
        x = float(v)
        if not math.isfinite(x) or x <= 0.0:
            raise UsageError(flag, f"must be a finite number > 0 s, got {v}")
    if getattr(args, "duration", None) is not None and float(args.duration) > MAX_DURATION_S:
        raise UsageError("--duration", f"must be <= {MAX_DURATION_S:g} s (MAX_DURATION_S), got {args.duration}")
    if getattr(args, "dt", None) is not None:
        try:
            physics_steps(float(args.dt), "--dt")
        except ValueError as exc:
            raise _as_usage(exc) from None
    if getattr(args, "uavs", None) is not None and not 1 <= args.uavs <= MAX_UAVS:
        raise UsageError("--uavs", f"must be in [1, {MAX_UAVS}] (MAX_UAVS), got {args.uavs}")
    if getattr(args, "seed", None) is not None and int(args.seed) < 0:
        raise UsageError("--seed", f"must be >= 0, got {args.seed}")


def prepare_scenario(args) -> Scenario:
    """The scenario of a process's command line: ``args.scenario`` (name or TOML path) with the
    ``--seed``, ``--dt``, ``--follower``, ``--labels``, ``--duration`` and ``--uavs`` overrides applied (more UAVs
    than the scenario has: copies in rows further back). Every process of a mission calls this with
    the same arguments, so they all fly the same scenario. Any problem raises
    :class:`companion.usage.UsageError` naming the flag or the scenario field."""
    _check_flags(args)
    scn = load_scenario(args.scenario)
    try:
        return _apply_overrides(scn, args)
    except UsageError:
        raise
    except ValueError as exc:
        raise _as_usage(exc) from None


def _apply_overrides(scn: Scenario, args) -> Scenario:
    ch = {}
    if args.seed is not None:
        ch["seed"] = int(args.seed)
    if getattr(args, "dt", None) is not None:
        ch["dt_s"] = float(args.dt)
    if getattr(args, "follower", None) is not None:
        ch["follower"] = replace(scn.follower, kind=args.follower)
    if args.duration is not None:
        ch["duration_s"] = float(args.duration)
        ch["obstacles"] = tuple(o for o in scn.obstacles if o.appear_s < float(args.duration))
    if getattr(args, "labels", None) is not None:      # issue 14: truth-index | label-free
        ch["sensing"] = replace(scn.sensing, labels=str(args.labels))
    if args.uavs is not None:
        uavs, offs = list(scn.uavs[:args.uavs]), list(scn.altitude_offsets_m[:args.uavs])
        for n in range(len(uavs), args.uavs):       # more UAVs than the scenario: a grid further back
            base = scn.uavs[n % len(scn.uavs)]
            row = n // len(scn.uavs)
            fwd = np.asarray(base.start_vel_enu_mps, dtype=np.float64)
            fwd = fwd / np.linalg.norm(fwd) if np.linalg.norm(fwd) > 0 else np.array([1.0, 0.0, 0.0])
            start = np.asarray(base.start_enu_m) - fwd * 60.0 * row + np.array([0.0, 0.0, 8.0 * row])
            uavs.append(replace(base, uav_id=max(u.uav_id for u in uavs) + 1,
                                            start_enu_m=tuple(float(x) for x in start)))
            if scn.altitude_offsets_m:
                offs.append(scn.altitude_offsets_m[n % len(scn.altitude_offsets_m)])
        ch["uavs"] = tuple(uavs)
        if scn.altitude_offsets_m:
            ch["altitude_offsets_m"] = tuple(offs)
        if scn.muav_id not in [u.uav_id for u in uavs]:
            ch["muav_id"] = uavs[0].uav_id
    return scn.replace(**ch) if ch else scn
