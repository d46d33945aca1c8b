"""Control laws of the simulated autopilot (pure: no jsbsim, no pymavlink).

Everything here is a pure function or a small class holding loop state with an
explicit :meth:`reset`. The SITL autopilot process wires them as:

* GUIDED with SET_ATTITUDE_TARGET, FBWA: roll/pitch targets + throttle ->
  :class:`AttitudeController` -> normalised aileron/elevator/rudder/throttle.
* LOITER / RTL / guided-timeout fallback: :func:`loiter_guidance` (roll target
  to circle a point) + :class:`SpeedHeightController` (pitch target and
  throttle to hold altitude and airspeed) -> :class:`AttitudeController`.
* FBWA stick mapping: :func:`fbwa_targets`.

Conventions: aircraft Euler angles as MAVLink/JSBSim (roll > 0 right wing down,
pitch > 0 nose up, yaw = NED heading), body rates p, q, r (FRD), rad and rad/s.
Surface commands are normalised as the Skyweave JSBSim model takes them:
aileron > 0 rolls right, elevator > 0 pitches nose DOWN, rudder > 0 yaws nose
LEFT, all in [-1, 1] added to the model's trim; throttle in [0, 1].
Positions/velocities for guidance are ENU (m, m/s); the loiter direction is
``+1`` counter-clockwise / ``-1`` clockwise seen from above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

from companion.constants import GRAVITY_MPS2

_TWO_PI = 2.0 * math.pi
#: Roll angle beyond which the turn feed-forwards stop growing, rad.
_MAX_TURN_ROLL_RAD = math.radians(80.0)
#: Integrators integrate the attitude error clipped to this, rad (no wind-up on large steps).
_I_ERR_CLIP_RAD = 0.05


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(a + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


def _finite(name: str, v) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return f


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class AttitudeSource(Protocol):
    """What the attitude loop reads (``sitl.jsbsim_sim.SimState`` satisfies it)."""

    roll_rad: float
    pitch_rad: float
    body_rates_rps: "tuple[float, float, float]"
    airspeed_mps: float
    beta_rad: float


@dataclass(frozen=True)
class SurfaceCommand:
    """Normalised actuator commands (see module doc for signs and ranges)."""

    aileron: float
    elevator: float
    rudder: float
    throttle: float


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of :class:`AttitudeController` (normalised surface per rad or rad/s).

    Defaults were tuned on the Skyweave JSBSim UAV at 25 m/s (a 30 deg bank step
    settles to 2 % in about 1.4 s, 0.3 deg overshoot, see scripts/bench_autopilot.py); all surface gains
    are scaled by ``ref_airspeed_mps / V`` with V clamped to
    ``[min_scaling_airspeed_mps, 2 ref]`` (the steady roll rate per aileron
    grows linearly with airspeed), as ArduPlane scales its loops with airspeed.
    """

    roll_kp: float = 1.6          # aileron per rad of roll error
    roll_ki: float = 1.0          # aileron per rad s (error clipped, see AttitudeController)
    roll_kd: float = 0.2          # aileron per rad/s of roll rate (damping)
    roll_i_limit: float = 0.2     # |integrator output| limit, normalised
    roll_k_ff_r: float = 0.5      # aileron per rad/s of turn yaw rate (C_l_r r overbanking: 0.24 from the
                                  # derivatives; 0.5 tuned in JSBSim, also covers the roll-yaw coupling)
    pitch_kp: float = 5.0          # elevator per rad of pitch error (sign handled inside)
    pitch_ki: float = 4.0
    pitch_kd: float = 0.5          # per rad/s of (q - q_turn)
    pitch_i_limit: float = 0.5
    pitch_k_ff_q: float = 1.0     # weight of the pitch-target rate in the pitch-rate reference
    pitch_ff_tau_s: float = 0.15  # low-pass time constant of that rate estimate, s
    elevator_per_alpha: float = 5.29  # elevator trim change per rad of trim alpha: C_m_alpha / C_m_de / 30 deg
    aileron_per_throttle: float = 0.044  # aileron against the propeller torque per unit throttle change at
                                         # ref airspeed (JSBSim trim: +0.0176 aileron at 0.40 throttle)
    yaw_k_beta: float = 1.5       # rudder per rad of sideslip
    yaw_k_r: float = 0.3          # rudder per rad/s of yaw-rate error from the coordinated rate
    yaw_ki_beta: float = 1.0      # rudder per rad s of integrated sideslip
    yaw_i_limit: float = 0.3
    yaw_k_ff_r: float = 0.23      # rudder per rad/s of turn yaw rate (cancels C_n_r r yaw damping)
    ref_airspeed_mps: float = 25.0
    min_scaling_airspeed_mps: float = 15.0

    def __post_init__(self) -> None:
        for nm in self.__dataclass_fields__:
            v = _finite(f"AttitudeGains.{nm}", getattr(self, nm))
            if v < 0.0:
                raise ValueError(f"AttitudeGains.{nm} must be >= 0, got {v}")
        if self.ref_airspeed_mps <= 0 or self.min_scaling_airspeed_mps <= 0:
            raise ValueError("AttitudeGains airspeeds must be > 0")


class AttitudeController:
    """Roll/pitch attitude hold with turn coordination (PI-D loops).

    * aileron = s (kp e_phi + ki int e_phi - kd p - k_ff r_turn), e_phi = roll_target - roll
    * elevator = -s (kp e_theta + ki int e_theta - kd (q - q_turn - k_ff q_target)),
      q_target = low-passed d(pitch_target)/dt, q_turn =
      (g/V) sin(phi) tan(phi) cos(theta) (the body pitch rate of a level coordinated turn)
    * rudder = s (-k_beta beta - ki int beta + k_r (r - r_turn) - k_ff r_turn), r_turn = (g/V) sin(phi) cos(theta)
      (the body yaw rate of a level coordinated turn)
    * throttle passes through (clipped to [0, 1])

    * optional elevator feed-forward ``-elevator_per_alpha (alpha_trim(V) - alpha_trim(V_0))``
      when ``trim_alpha_fn`` (e.g. ``AircraftEnvelope.trim_alpha_at``) and the airspeed
      ``trim_airspeed_mps`` the surfaces were trimmed at are given: the trim elevator
      changes with airspeed faster than the pitch integrator follows during an
      along-track acceleration.
    * optional aileron feed-forward ``aileron_per_throttle s^2 (throttle - trim_throttle)``
      against the propeller torque when ``trim_throttle`` (the throttle the surfaces
      were trimmed at) is given.

    s = airspeed scaler (see :class:`AttitudeGains`). Integrators are clamped
    (anti-windup), integrate the error clipped to +-0.05 rad (so a large step
    does not wind them up) and freeze while the surface saturates in the same
    direction.
    """

    def __init__(self, gains: AttitudeGains = AttitudeGains(), dt_s: float = 1.0 / 120.0,
                 max_roll_rad: float = math.radians(60.0), max_pitch_rad: float = math.radians(30.0),
                 trim_alpha_fn: Callable[[float], float] | None = None,
                 trim_airspeed_mps: float | None = None, trim_throttle: float | None = None):
        self.gains = gains
        if (trim_alpha_fn is None) != (trim_airspeed_mps is None):
            raise ValueError("trim_alpha_fn and trim_airspeed_mps must be given together")
        self.trim_alpha_fn = trim_alpha_fn
        self.trim_airspeed_mps = None if trim_airspeed_mps is None else _finite("trim_airspeed_mps",
                                                                               trim_airspeed_mps)
        self._alpha_ref = None if trim_alpha_fn is None else float(trim_alpha_fn(self.trim_airspeed_mps))
        self.trim_throttle = None if trim_throttle is None else _finite("trim_throttle", trim_throttle)
        self.dt_s = _finite("dt_s", dt_s)
        if self.dt_s <= 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.max_roll_rad = _finite("max_roll_rad", max_roll_rad)
        self.max_pitch_rad = _finite("max_pitch_rad", max_pitch_rad)
        self.reset()

    def reset(self) -> None:
        """Zero the integrators."""
        self._i_roll = 0.0
        self._i_pitch = 0.0
        self._i_yaw = 0.0
        self._prev_pitch_target: float | None = None
        self._q_ff = 0.0

    @property
    def integrators(self) -> tuple[float, float]:
        """(roll, pitch) integrator outputs, normalised surface (for logging/tests)."""
        return self._i_roll, self._i_pitch

    def scaler(self, airspeed_mps: float) -> float:
        g = self.gains
        v = _clip(airspeed_mps, g.min_scaling_airspeed_mps, 2.0 * g.ref_airspeed_mps)
        return g.ref_airspeed_mps / v

    def update(self, roll_target_rad: float, pitch_target_rad: float, throttle: float,
               state: AttitudeSource) -> SurfaceCommand:
        """One loop step (dt_s): targets + current state -> normalised surfaces.

        ``ValueError`` for non-finite targets or throttle. Targets are clipped to
        +-max_roll_rad / +-max_pitch_rad. (Written for speed: it runs every physics step.)
        """
        return SurfaceCommand(*self.update_surfaces(roll_target_rad, pitch_target_rad, throttle, state))

    def update_surfaces(self, roll_target_rad: float, pitch_target_rad: float, throttle: float,
                        state: AttitudeSource) -> tuple[float, float, float, float]:
        """:meth:`update` as a plain ``(aileron, elevator, rudder, throttle)`` tuple, the same numbers
        (the SITL's 120 Hz loop: building the frozen :class:`SurfaceCommand` cost ~6 us a step, issue 16)."""
        g = self.gains
        phi_t, th_t, thr = float(roll_target_rad), float(pitch_target_rad), float(throttle)
        if not math.isfinite(phi_t + th_t + thr):
            raise ValueError(f"roll/pitch targets and throttle must be finite, got "
                             f"{roll_target_rad!r}, {pitch_target_rad!r}, {throttle!r}")
        mr, mp = self.max_roll_rad, self.max_pitch_rad
        phi_t = -mr if phi_t < -mr else mr if phi_t > mr else phi_t
        th_t = -mp if th_t < -mp else mp if th_t > mp else th_t
        thr = 0.0 if thr < 0.0 else 1.0 if thr > 1.0 else thr
        phi, theta = float(state.roll_rad), float(state.pitch_rad)
        p, q, r = state.body_rates_rps
        p, q, r = float(p), float(q), float(r)
        v = float(state.airspeed_mps)
        v = v if v > 1.0 else 1.0
        vs = v if v > g.min_scaling_airspeed_mps else g.min_scaling_airspeed_mps
        vs = vs if vs < 2.0 * g.ref_airspeed_mps else 2.0 * g.ref_airspeed_mps
        s = g.ref_airspeed_mps / vs
        dt = self.dt_s
        gv = GRAVITY_MPS2 / v
        phi_c = -_MAX_TURN_ROLL_RAD if phi < -_MAX_TURN_ROLL_RAD else _MAX_TURN_ROLL_RAD \
            if phi > _MAX_TURN_ROLL_RAD else phi
        sin_phi, cos_theta = math.sin(phi_c), math.cos(theta)
        r_turn = gv * sin_phi * cos_theta
        # ---- roll ----
        e_phi = wrap_pi(phi_t - phi)
        a_p = s * (g.roll_kp * e_phi - g.roll_kd * p - g.roll_k_ff_r * r_turn)
        if self.trim_throttle is not None:
            # propeller torque changes with throttle; the trim aileron covers trim_throttle
            a_p += g.aileron_per_throttle * s * s * (thr - self.trim_throttle)
        i_r = self._i_roll
        if not ((a_p + i_r >= 1.0 and e_phi > 0) or (a_p + i_r <= -1.0 and e_phi < 0)):
            e_i = -_I_ERR_CLIP_RAD if e_phi < -_I_ERR_CLIP_RAD else _I_ERR_CLIP_RAD \
                if e_phi > _I_ERR_CLIP_RAD else e_phi
            i_r += s * g.roll_ki * e_i * dt
            i_r = -g.roll_i_limit if i_r < -g.roll_i_limit else g.roll_i_limit if i_r > g.roll_i_limit else i_r
            self._i_roll = i_r
        aileron = a_p + i_r
        aileron = -1.0 if aileron < -1.0 else 1.0 if aileron > 1.0 else aileron
        # ---- pitch (elevator > 0 is nose down) ----
        e_th = th_t - theta
        q_turn = gv * sin_phi * math.tan(phi_c) * cos_theta
        # pitch-target rate feed-forward (targets may arrive as steps at the setpoint rate:
        # differentiate and low-pass with g.pitch_ff_tau_s)
        raw = 0.0 if self._prev_pitch_target is None else (th_t - self._prev_pitch_target) / dt
        self._prev_pitch_target = th_t
        k_f = dt / g.pitch_ff_tau_s
        self._q_ff += (raw - self._q_ff) * (k_f if k_f < 1.0 else 1.0)
        q_ref = q_turn + g.pitch_k_ff_q * self._q_ff
        pd = s * (g.pitch_kp * e_th - g.pitch_kd * (q - q_ref))
        i_p = self._i_pitch
        up = pd + i_p
        if not ((up >= 1.0 and e_th > 0) or (up <= -1.0 and e_th < 0)):
            e_i = -_I_ERR_CLIP_RAD if e_th < -_I_ERR_CLIP_RAD else _I_ERR_CLIP_RAD \
                if e_th > _I_ERR_CLIP_RAD else e_th
            i_p += s * g.pitch_ki * e_i * dt
            i_p = -g.pitch_i_limit if i_p < -g.pitch_i_limit else g.pitch_i_limit if i_p > g.pitch_i_limit else i_p
            self._i_pitch = i_p
        ff = 0.0
        if self.trim_alpha_fn is not None:
            # trim elevator follows the trim angle of attack as the airspeed changes
            ff = -g.elevator_per_alpha * (float(self.trim_alpha_fn(v)) - self._alpha_ref)
        elevator = ff - (pd + i_p)
        elevator = -1.0 if elevator < -1.0 else 1.0 if elevator > 1.0 else elevator
        # ---- yaw: coordination (rudder > 0 yaws nose left) ----
        beta = float(state.beta_rad)
        r_p = s * (-g.yaw_k_beta * beta + g.yaw_k_r * (r - r_turn) - g.yaw_k_ff_r * r_turn)
        i_y = self._i_yaw
        if not ((r_p + i_y >= 1.0 and beta < 0) or (r_p + i_y <= -1.0 and beta > 0)):
            i_y -= s * g.yaw_ki_beta * beta * dt
            i_y = -g.yaw_i_limit if i_y < -g.yaw_i_limit else g.yaw_i_limit if i_y > g.yaw_i_limit else i_y
            self._i_yaw = i_y
        rudder = r_p + i_y
        rudder = -1.0 if rudder < -1.0 else 1.0 if rudder > 1.0 else rudder
        return aileron, elevator, rudder, thr


@dataclass(frozen=True)
class SpeedHeightGains:
    """Gains of :class:`SpeedHeightController` (a simple TECS-like split).

    Pitch target = pitch_trim + k_h (h_t - h) + k_hdot (hdot_t - hdot) + integral, clipped to
    +-max_pitch; hdot_t = clip(k_h_to_hdot (h_t - h), +-max_climb). Throttle =
    trim_throttle + k_v (V_t - V) + k_vi int(V_t - V) + k_climb hdot_t.
    """

    k_h_to_hdot: float = 0.25        # 1/s: altitude error -> climb-rate target
    max_climb_mps: float = 3.0
    max_sink_mps: float = 3.0
    k_hdot: float = 0.06             # rad per m/s of climb-rate error
    k_hdot_i: float = 0.02           # rad per m of integrated climb-rate error
    pitch_i_limit_rad: float = math.radians(8.0)
    max_pitch_rad: float = math.radians(15.0)
    min_pitch_rad: float = math.radians(-15.0)
    k_v: float = 0.08                # throttle per m/s of airspeed error
    k_vi: float = 0.03               # throttle per m of integrated airspeed error
    throttle_i_limit: float = 0.3
    k_climb: float = 0.08            # throttle per m/s of climb-rate target (energy feed-forward)


class SpeedHeightController:
    """Altitude + airspeed hold -> (pitch target, throttle). Explicit :meth:`reset`."""

    def __init__(self, trim_throttle: float, trim_pitch_rad: float,
                 gains: SpeedHeightGains = SpeedHeightGains(), dt_s: float = 1.0 / 120.0):
        self.gains = gains
        self.trim_throttle = _clip(_finite("trim_throttle", trim_throttle), 0.0, 1.0)
        self.trim_pitch_rad = _finite("trim_pitch_rad", trim_pitch_rad)
        self.dt_s = _finite("dt_s", dt_s)
        if self.dt_s <= 0:
            raise ValueError("dt_s must be > 0")
        self.reset()

    def reset(self) -> None:
        """Zero the integrators."""
        self._i_pitch = 0.0
        self._i_thr = 0.0

    def update(self, altitude_target_m: float, airspeed_target_mps: float, altitude_m: float,
               climb_rate_mps: float, airspeed_mps: float) -> tuple[float, float]:
        """Returns (pitch_target_rad, throttle). Altitudes ENU z / AMSL, m; climb rate up, m/s."""
        g = self.gains
        ht = _finite("altitude_target_m", altitude_target_m)
        vt = _finite("airspeed_target_mps", airspeed_target_mps)
        h = _finite("altitude_m", altitude_m)
        hd = _finite("climb_rate_mps", climb_rate_mps)
        v = _finite("airspeed_mps", airspeed_mps)
        dt = self.dt_s
        hdot_t = _clip(g.k_h_to_hdot * (ht - h), -g.max_sink_mps, g.max_climb_mps)
        e_hd = hdot_t - hd
        self._i_pitch = _clip(self._i_pitch + g.k_hdot_i * e_hd * dt, -g.pitch_i_limit_rad, g.pitch_i_limit_rad)
        pitch = _clip(self.trim_pitch_rad + g.k_hdot * e_hd + self._i_pitch + math.atan2(hdot_t, max(v, 1.0)),
                      g.min_pitch_rad, g.max_pitch_rad)
        e_v = vt - v
        self._i_thr = _clip(self._i_thr + g.k_vi * e_v * dt, -g.throttle_i_limit, g.throttle_i_limit)
        thr = _clip(self.trim_throttle + g.k_v * e_v + self._i_thr + g.k_climb * hdot_t, 0.0, 1.0)
        return pitch, thr


@dataclass(frozen=True)
class LoiterParams:
    """Parameters of :func:`loiter_guidance`."""

    k_orbit: float = 2.0                 # vector-field gain on the normalised radial error
    k_track: float = 1.2                 # roll (rad) per rad of track error
    max_roll_rad: float = math.radians(45.0)


def loiter_guidance(position_enu_m, velocity_enu_mps, center_enu_m, radius_m: float, direction: int = -1,
                    params: LoiterParams = LoiterParams()) -> float:
    """Roll target (rad, aircraft convention) to circle ``center_enu_m`` at ``radius_m``.

    Vector-field orbit following (Beard & McLain, ch. 10): desired track
    chi_d = angle_of(p - c) + dir (pi/2 + atan(k_orbit (d - R)/R)); roll =
    -dir atan(V_h^2/(g R)) (coordinated-turn feed-forward) - k_track wrap(chi_d - chi),
    clipped to +-max_roll. Track angles are the paper's (ENU, CCW from east);
    a CCW turn (dir = +1) needs a negative (left) roll. ``direction`` = +1 CCW,
    -1 CW (ArduPlane's default loiter is clockwise). Altitude is handled by
    :class:`SpeedHeightController`.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 (CCW) or -1 (CW), got {direction!r}")
    r = _finite("radius_m", radius_m)
    if r <= 0.0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    px, py = _finite("position_e", position_enu_m[0]), _finite("position_n", position_enu_m[1])
    cx, cy = _finite("center_e", center_enu_m[0]), _finite("center_n", center_enu_m[1])
    vx, vy = _finite("velocity_e", velocity_enu_mps[0]), _finite("velocity_n", velocity_enu_mps[1])
    dx, dy = px - cx, py - cy
    d = math.hypot(dx, dy)
    ang = math.atan2(dy, dx)
    chi_d = ang + direction * (math.pi / 2 + math.atan(params.k_orbit * (d - r) / r))
    vh = math.hypot(vx, vy)
    chi = math.atan2(vy, vx) if vh > 0.5 else chi_d
    ff = -direction * math.atan(vh * vh / (GRAVITY_MPS2 * r)) if d > 0.5 * r else 0.0
    roll = ff - params.k_track * wrap_pi(chi_d - chi)
    return _clip(roll, -params.max_roll_rad, params.max_roll_rad)


@dataclass(frozen=True)
class FbwaLimits:
    """ArduPlane-like FBWA limits (defaults: LIM_ROLL_CD 4500, LIM_PITCH_MAX 2000, LIM_PITCH_MIN -2500)."""

    max_roll_rad: float = math.radians(45.0)
    max_pitch_rad: float = math.radians(20.0)
    min_pitch_rad: float = math.radians(-25.0)


def fbwa_targets(stick_roll: float, stick_pitch: float, stick_throttle: float,
                 limits: FbwaLimits = FbwaLimits()) -> tuple[float, float, float]:
    """FBWA: sticks in [-1, 1] (pitch > 0 = pull = nose up), throttle in [0, 1] ->
    (roll_target_rad, pitch_target_rad, throttle). Out-of-range sticks are clipped."""
    sr = _clip(_finite("stick_roll", stick_roll), -1.0, 1.0)
    sp = _clip(_finite("stick_pitch", stick_pitch), -1.0, 1.0)
    st = _clip(_finite("stick_throttle", stick_throttle), 0.0, 1.0)
    pitch = sp * limits.max_pitch_rad if sp >= 0 else -sp * limits.min_pitch_rad
    return sr * limits.max_roll_rad, pitch, st
