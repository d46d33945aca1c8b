"""Companion-side conversion: ENU acceleration command -> SET_ATTITUDE_TARGET fields.

A pure function plus a small stateful wrapper with explicit ``reset()``; no
pymavlink import: the caller encodes the returned frozen record.

Chain (one call per control period, with the UAV's current velocity):

1. eq. (7)-(9) (:func:`companion.kinetics.accel_to_controls`): acceleration ->
   paper bank phi, load factor n, thrust T, at the current (V, gamma, chi) from
   the ENU velocity (airspeed = ground speed, no wind, as in the paper).
2. :func:`companion.kinetics.saturate_controls` to the aircraft envelope
   (bank, load factor incl. stall, thrust 0..T_max(V)); the acceleration the
   saturated controls achieve (:func:`companion.kinetics.controls_to_accel`) is
   returned too, so callers see what is achievable.
3. Attitude target as ArduPlane GUIDED / PX4 fixed-wing offboard interpret
   SET_ATTITUDE_TARGET:

   * roll = -phi (aircraft roll, right wing down positive; the paper's phi is
     positive for a left turn, see :mod:`companion.kinetics`),
   * pitch = gamma_ref + gamma_dot * horizon_s + alpha(n, V) cos(roll): the
     reference flight-path angle (the measured one, or the tracker's integrated
     reference, see below), plus the commanded flight-path change over the attitude
     loop's lag (``horizon_s``, default 0.12 s; gamma_dot from the corrected
     eq. (5) with the saturated n, phi), plus the angle of attack that produces
     the load factor n (level trim alpha from the envelope's trim table plus
     (n - 1) C_L,1g / C_L,alpha) at the airspeed one horizon ahead
     (V + V_dot horizon_s, V_dot from eq. (4): without it an along-track
     acceleration makes the aircraft climb), projected by the bank,
   * thrust = T / T_max(V) in [0, 1] (normalised by the motor's full-throttle
     thrust at the current airspeed; the autopilot uses it as throttle), T from
     eq. (9) at gamma + gamma_dot * thrust_lead_s (propeller spin-up lag),
   * yaw = the current heading (ignored by ArduPlane / PX4 fixed wing, but the
     quaternion must contain one),
   * quaternion (w, x, y, z): body FRD w.r.t. NED, from
     :func:`companion.frames.euler_to_quaternion`,
   * type_mask 7: ignore body roll/pitch/yaw rates, use attitude and thrust.

Stateful form (recommended for a companion that sends setpoints in a loop):
:class:`AccelSetpointTracker` builds the pitch on a reference flight-path
angle that integrates the commanded gamma_dot between calls instead of on the
measured gamma; the memoryless form feeds any flight-path error back into the
pitch target, so a constant vertical command gives a growing vertical
acceleration and a level turn slowly sinks. The thrust is led by the
propeller's spin-up lag (``thrust_lead_s``).

Documented limits: |roll| <= envelope.max_bank_rad, n in [min_load_factor,
min(max_load_factor, stall)], pitch clipped to +-``max_pitch_rad`` (default
20 deg), thrust in [0, 1]; airspeed below 1 m/s raises ``ValueError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import frames
from companion import kinetics as K
from companion.envelope import AircraftEnvelope, load_envelope

#: SET_ATTITUDE_TARGET type_mask: ignore body roll, pitch and yaw rates (1 | 2 | 4).
TYPE_MASK_ATTITUDE_THRUST = 7

#: Default lead time of the pitch target, s. Tuned on the Skyweave UAV with the
#: sitl.control attitude loop (about half the flight-path time constant
#: 2 m / (rho V S C_L,alpha) = 0.23 s at 25 m/s): with it constant vertical,
#: lateral and along-track acceleration commands are achieved within about 17 %
#: at 2 s from 22.5 to 30 m/s (scripts/bench_autopilot.py); 0.3 s overshoots a
#: vertical command by about 30 %. A tighter attitude loop needs a shorter lead.
DEFAULT_HORIZON_S = 0.12

#: Default lead of :class:`AccelSetpointTracker` (its integrated reference removes the
#: need for most of the memoryless form's lead), s.
DEFAULT_TRACKER_HORIZON_S = 0.05

#: Default thrust lead, s: about the spin-up time constant of the Skyweave UAV's
#: propeller at full power (aircraft/README.md); 0 disables it.
DEFAULT_THRUST_LEAD_S = 0.4

#: Default pitch target limit, rad.
DEFAULT_MAX_PITCH_RAD = math.radians(20.0)


@dataclass(frozen=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET fields plus what the conversion did (SI, radians).

    ``roll_rad``, ``pitch_rad``, ``yaw_rad``: MAVLink ZYX Euler angles (NED
    body); ``quaternion_wxyz`` is the same attitude; ``thrust`` in [0, 1];
    ``type_mask`` 7. Diagnostics: the paper controls before and after
    saturation, the commanded and the achievable ENU acceleration, whether
    anything was saturated, the measured flight-path angle ``gamma_rad``, the
    reference the pitch was built on ``gamma_ref_rad`` and the commanded
    (saturated) flight-path rate ``gamma_dot_rps``.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float
    quaternion_wxyz: tuple[float, float, float, float]
    type_mask: int
    body_rates_rps: tuple[float, float, float]
    bank_rad: float
    load_factor: float
    thrust_n: float
    requested: K.Controls
    commanded_accel_enu_mps2: np.ndarray
    achieved_accel_enu_mps2: np.ndarray
    saturated: bool
    gamma_rad: float = 0.0
    gamma_ref_rad: float = 0.0
    gamma_dot_rps: float = 0.0


_DEFAULT_ENV: list[AircraftEnvelope] = []


def default_envelope() -> AircraftEnvelope:
    """The committed Skyweave envelope (loaded once; :func:`reset_default_envelope` clears it)."""
    if not _DEFAULT_ENV:
        _DEFAULT_ENV.append(load_envelope())
    return _DEFAULT_ENV[0]


def reset_default_envelope() -> None:
    """Forget the cached default envelope and parameters (e.g. after envelope.json was rewritten)."""
    _DEFAULT_ENV.clear()
    _PARAMS_CACHE.clear()


def accel_to_attitude_setpoint(accel_enu_mps2, velocity_enu_mps, yaw_rad: float,
                               envelope: AircraftEnvelope | None = None, *,
                               horizon_s: float = DEFAULT_HORIZON_S,
                               max_pitch_rad: float = DEFAULT_MAX_PITCH_RAD,
                               paper: bool = False, gamma_ref_rad: float | None = None,
                               thrust_lead_s: float = DEFAULT_THRUST_LEAD_S) -> AttitudeSetpoint:
    """ENU acceleration command ``[3]`` m/s^2 + current ENU velocity ``[3]`` m/s -> setpoint.

    ``yaw_rad``: current NED heading (goes into the quaternion only).
    ``thrust_lead_s``: the thrust is eq. (9) at the flight-path angle
    gamma + gamma_dot * thrust_lead_s (compensates the propeller's spin-up lag
    while the climb angle changes); ``thrust_n`` in the record stays the
    un-led eq. (9) value.
    ``gamma_ref_rad``: flight-path angle the pitch is built on (default: the
    measured one). :class:`AccelSetpointTracker` passes the integral of the
    commanded flight-path rate, which removes the drift of the memoryless form
    (pitch built on the measured gamma feeds back any flight-path error).
    ``paper=True`` uses the paper's literal eq. (7) arctan (see kinetics).
    Raises ``ValueError`` for non-finite input, wrong shapes, speed < 1 m/s
    or a non-positive horizon.
    """
    env = envelope if envelope is not None else default_envelope()
    a = np.asarray(accel_enu_mps2, dtype=np.float64)
    v = np.asarray(velocity_enu_mps, dtype=np.float64)
    if a.shape != (3,) or v.shape != (3,):
        raise ValueError(f"accel_enu_mps2 and velocity_enu_mps must have shape (3,), got {a.shape}, {v.shape}")
    ax, ay, az = (float(c) for c in a)
    ve, vn, vu = (float(c) for c in v)
    yaw = float(yaw_rad)
    h = float(horizon_s)
    if not all(math.isfinite(c) for c in (ax, ay, az, ve, vn, vu, yaw)):
        raise ValueError(f"accel_enu_mps2, velocity_enu_mps and yaw_rad must be finite, got {a}, {v}, {yaw_rad!r}")
    if not math.isfinite(h) or h < 0.0:
        raise ValueError(f"horizon_s must be finite and >= 0, got {horizon_s!r}")
    thrust_lead_s = float(thrust_lead_s)
    if not math.isfinite(thrust_lead_s) or thrust_lead_s < 0.0:
        raise ValueError(f"thrust_lead_s must be finite and >= 0, got {thrust_lead_s!r}")
    # current (V, gamma, chi) as companion.kinetics.state_from_velocity (scalar path)
    vh = math.hypot(ve, vn)
    V = math.hypot(vh, vu)
    if V < K.MIN_MODEL_AIRSPEED_MPS:
        raise ValueError(f"speed must be >= {K.MIN_MODEL_AIRSPEED_MPS} m/s, got {V}")
    gam = math.atan(vu / V) if paper else math.atan2(vu, vh)
    chi = math.atan2(vn, ve)
    par = _params_of(env)
    # eq. (7)-(9), envelope saturation, achieved acceleration: the companion.kinetics cores
    # (inputs validated above), on floats
    req = K.accel_to_controls_core(ax, ay, az, V, gam, chi, par, paper=paper)
    sat = K.saturate_controls_core(*req, V, env)
    phi, n, t_n = (float(c) for c in sat)
    achieved = np.array([float(c) for c in K.controls_to_accel_core(phi, n, t_n, V, gam, chi, par)])
    saturated = any(abs(float(x) - float(y)) > 1e-9 for x, y in zip(sat, req))
    v_dot, gamma_dot, _ = (float(c) for c in K.path_rates_core(phi, n, t_n, V, gam, par))
    roll = -phi
    # angle of attack for n at the airspeed the aircraft will have one horizon ahead
    v_lead = max(V + v_dot * h, 1.0)
    alpha = float(env.alpha_for_load_factor(v_lead, n))
    g_ref = gam if gamma_ref_rad is None else float(gamma_ref_rad)
    if not math.isfinite(g_ref):
        raise ValueError(f"gamma_ref_rad must be finite, got {gamma_ref_rad!r}")
    pitch = g_ref + gamma_dot * h + alpha * math.cos(roll)
    pitch = max(-max_pitch_rad, min(max_pitch_rad, pitch))
    t_max = float(env.max_thrust_at(V))
    # thrust lead: eq. (9) evaluated at the flight-path angle one propeller lag ahead
    # (the fixed-pitch propeller spins up with a ~0.4 s time constant)
    if thrust_lead_s > 0.0:
        t_lead = float(K.accel_to_controls_core(ax, ay, az, V, gam + gamma_dot * thrust_lead_s, chi, par,
                                                paper=paper)[2])
        t_lead = min(max(t_lead, 0.0), t_max)
    else:
        t_lead = t_n
    thrust = max(0.0, min(1.0, t_lead / t_max)) if t_max > 0 else 0.0
    q = frames.euler_to_quaternion(roll, pitch, yaw)
    a_ro = a.copy()
    a_ro.flags.writeable = False
    achieved.flags.writeable = False
    return AttitudeSetpoint(
        roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, thrust=thrust, quaternion_wxyz=q,
        type_mask=TYPE_MASK_ATTITUDE_THRUST, body_rates_rps=(0.0, 0.0, 0.0), bank_rad=phi,
        load_factor=n, thrust_n=t_n, requested=K.Controls(*req), commanded_accel_enu_mps2=a_ro,
        achieved_accel_enu_mps2=achieved, saturated=saturated, gamma_rad=gam, gamma_ref_rad=g_ref,
        gamma_dot_rps=gamma_dot)


class AccelSetpointTracker:
    """Stateful companion-side converter: ENU acceleration commands -> setpoints over time.

    Holds the reference flight-path angle gamma_ref: on each call it advances by
    the previous call's commanded (saturated) gamma_dot times the elapsed time,
    is kept within ``max_gamma_error_rad`` of the measured gamma (no wind-up when
    the aircraft cannot follow), and the pitch target is built on it
    (:func:`accel_to_attitude_setpoint` with ``gamma_ref_rad``). A constant
    vertical acceleration command then gives a constant achieved vertical
    acceleration instead of a growing one, and a level turn does not sink.
    The reference restarts from the measured gamma after :meth:`reset`, on the
    first call, when time does not increase, or after a gap above ``max_gap_s``.
    """

    def __init__(self, envelope: AircraftEnvelope | None = None, *, horizon_s: float = DEFAULT_TRACKER_HORIZON_S,
                 max_gamma_error_rad: float = math.radians(5.0), max_gap_s: float = 1.0,
                 max_pitch_rad: float = DEFAULT_MAX_PITCH_RAD, paper: bool = False,
                 thrust_lead_s: float = DEFAULT_THRUST_LEAD_S):
        self.envelope = envelope if envelope is not None else default_envelope()
        self.horizon_s = float(horizon_s)
        self.max_gamma_error_rad = float(max_gamma_error_rad)
        self.max_gap_s = float(max_gap_s)
        self.max_pitch_rad = float(max_pitch_rad)
        self.paper = bool(paper)
        self.thrust_lead_s = float(thrust_lead_s)
        for nm in ("horizon_s", "max_gamma_error_rad", "max_gap_s", "max_pitch_rad", "thrust_lead_s"):
            v = getattr(self, nm)
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"AccelSetpointTracker.{nm} must be finite and >= 0, got {v}")
        self.reset()

    def reset(self) -> None:
        """Forget the reference flight path (the next call starts from the measured one)."""
        self._t: float | None = None
        self._gamma_ref = 0.0
        self._gamma_dot = 0.0

    def update(self, time_s: float, accel_enu_mps2, velocity_enu_mps, yaw_rad: float) -> AttitudeSetpoint:
        """Setpoint for the command at ``time_s`` (s, any monotonic clock) and the current velocity."""
        t = float(time_s)
        if not math.isfinite(t):
            raise ValueError(f"time_s must be finite, got {time_s!r}")
        v = np.asarray(velocity_enu_mps, dtype=np.float64)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise ValueError(f"velocity_enu_mps must be 3 finite numbers, got {velocity_enu_mps!r}")
        vh = math.hypot(float(v[0]), float(v[1]))
        gam = math.atan2(float(v[2]), vh)
        if self._t is None or not (0.0 < t - self._t <= self.max_gap_s):
            ref = gam
        else:
            ref = self._gamma_ref + self._gamma_dot * (t - self._t)
            ref = max(gam - self.max_gamma_error_rad, min(gam + self.max_gamma_error_rad, ref))
        sp = accel_to_attitude_setpoint(accel_enu_mps2, v, yaw_rad, self.envelope, horizon_s=self.horizon_s,
                                        max_pitch_rad=self.max_pitch_rad, paper=self.paper, gamma_ref_rad=ref,
                                        thrust_lead_s=self.thrust_lead_s)
        self._t, self._gamma_ref, self._gamma_dot = t, ref, sp.gamma_dot_rps
        return sp


_PARAMS_CACHE: dict[int, tuple[AircraftEnvelope, K.PointMassParams]] = {}


def _params_of(env: AircraftEnvelope) -> K.PointMassParams:
    """PointMassParams of ``env``, cached by identity (envelopes are frozen)."""
    hit = _PARAMS_CACHE.get(id(env))
    if hit is not None and hit[0] is env:
        return hit[1]
    par = K.PointMassParams.from_envelope(env)
    if len(_PARAMS_CACHE) > 16:
        _PARAMS_CACHE.clear()
    _PARAMS_CACHE[id(env)] = (env, par)
    return par
