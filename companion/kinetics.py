"""Point-mass fixed-wing kinetics of the paper (eq. (1)-(9)), pure numpy.

State ``x`` (``[6]`` or ``[P, 6]`` float64), named by the index constants below:

* ``X_M``, ``Y_M``, ``Z_M``: ENU position x (east), y (north), z (up), m
  (``POSITION`` is the slice of all three)
* ``AIRSPEED_MPS``: V, m/s, airspeed (= ground speed, no wind, as in the paper)
* ``GAMMA_RAD``: gamma, rad, flight-path angle, positive climbing
* ``CHI_RAD``: chi, rad, track angle from ENU x (east) toward y (north), CCW

Controls (:class:`Controls`): bank angle ``bank_rad`` (phi), load factor
``load_factor`` (n = L/(m g)) and thrust ``thrust_n`` (T).

Sign of the bank angle: the paper's eq. (6) ``chi_dot = L sin(phi)/(m V cos gamma)``
makes a positive phi *increase* chi, i.e. turn counter-clockwise seen from
above (to the left), because chi is measured CCW from east; eq. (7) is
consistent with that (phi > 0 for an acceleration to the left of the track).
This module keeps the paper's sign, so ``bank_rad`` here is the *paper* phi.
The aircraft roll angle (MAVLink / JSBSim, positive right wing down, turning
right) is ``roll = -phi``; :mod:`companion.setpoint` does that conversion.

Paper vs physics
----------------
* eq. (5) is misprinted in the paper as ``gamma_dot = g/V((L - cos phi)/(g m) - cos gamma)``,
  which is dimensionally wrong. The correct form (and the one eq. (8) is derived
  from) is ``gamma_dot = g/V (n cos phi - cos gamma)`` with ``n = L/(m g)``: the
  default here. ``paper=True`` evaluates the printed expression literally with
  ``L = n m g`` in newtons (for reproduction only; it is not physical).
* eq. (7) uses ``arctan`` of a ratio, which loses the quadrant when the vertical
  term ``cos(gamma)(a_z + g) - sin(gamma)(...)`` is negative (a command to
  accelerate downward faster than gravity) and then yields a negative load factor
  from eq. (8). Default: ``atan2`` with ``n >= 0`` (the bank may exceed 90 deg
  before saturation); ``paper=True`` reproduces the printed ``arctan``.
* The paper defines ``gamma = arctan(z_dot / V)``; the consistent definition with
  eq. (3) is ``gamma = arcsin(z_dot / V) = atan2(z_dot, |v_horizontal|)`` (default
  in :func:`state_from_velocity`).

Drag: the documented parabolic polar ``D = q S (C_D0 + k C_L^2)`` with
``q = rho V^2 / 2`` and ``C_L = n m g / (q S)`` (parameters from
:class:`companion.envelope.AircraftEnvelope`, the same polar the JSBSim model
uses below the stall).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.constants import AIR_DENSITY_SEA_LEVEL_KGPM3, GRAVITY_MPS2

# ---- named state indices ----
X_M = 0
Y_M = 1
Z_M = 2
AIRSPEED_MPS = 3
GAMMA_RAD = 4
CHI_RAD = 5
STATE_DIM = 6
#: slice of the ENU position in the state vector
POSITION = slice(X_M, Z_M + 1)

# ---- named control indices (for ``Controls.as_array``) ----
BANK_RAD = 0
LOAD_FACTOR = 1
THRUST_N = 2
CONTROL_DIM = 3

#: Smallest airspeed accepted by the kinetics (eq. (5)-(6) divide by V), m/s.
MIN_MODEL_AIRSPEED_MPS = 1.0


@dataclass(frozen=True)
class PointMassParams:
    """Parameters of eq. (4)-(9): mass, wing area, drag polar, air density, gravity."""

    mass_kg: float
    wing_area_m2: float
    cd0: float
    k_induced: float
    air_density_kgpm3: float = AIR_DENSITY_SEA_LEVEL_KGPM3
    gravity_mps2: float = GRAVITY_MPS2

    def __post_init__(self) -> None:
        for nm in ("mass_kg", "wing_area_m2", "air_density_kgpm3", "gravity_mps2"):
            v = float(getattr(self, nm))
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"PointMassParams.{nm} must be finite and > 0, got {v}")
        for nm in ("cd0", "k_induced"):
            v = float(getattr(self, nm))
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f"PointMassParams.{nm} must be finite and >= 0, got {v}")

    @classmethod
    def from_envelope(cls, env) -> "PointMassParams":
        """Build from an :class:`companion.envelope.AircraftEnvelope`."""
        return cls(mass_kg=env.mass_kg, wing_area_m2=env.wing_area_m2, cd0=env.cd0,
                   k_induced=env.k_induced, air_density_kgpm3=env.air_density_kgpm3)


@dataclass(frozen=True)
class Controls:
    """Real control inputs of the paper (Section II-A): scalars or ``[P]`` arrays.

    ``bank_rad``: phi, the paper's sign (positive increases chi, see module doc).
    ``load_factor``: n = L / (m g), dimensionless. ``thrust_n``: T, newtons.
    """

    bank_rad: np.ndarray
    load_factor: np.ndarray
    thrust_n: np.ndarray

    def __post_init__(self) -> None:
        names = ("bank_rad", "load_factor", "thrust_n")
        arrs = [np.array(getattr(self, nm), dtype=np.float64) for nm in names]  # copies
        shapes = {a.shape for a in arrs}
        if len(shapes) > 1:
            try:
                shape = np.broadcast_shapes(*shapes)
            except ValueError as exc:
                raise ValueError(f"Controls: fields do not broadcast: {[a.shape for a in arrs]}") from exc
            arrs = [np.array(np.broadcast_to(a, shape)) for a in arrs]
        for nm, a in zip(names, arrs):
            if not np.isfinite(a).all():
                raise ValueError(f"Controls.{nm} must be finite, got {a}")
            a.flags.writeable = False
            object.__setattr__(self, nm, a)

    def as_array(self) -> np.ndarray:
        """``[..., 3]`` array ordered by ``BANK_RAD, LOAD_FACTOR, THRUST_N``."""
        return np.stack([self.bank_rad, self.load_factor, self.thrust_n], axis=-1)

    @classmethod
    def from_array(cls, u) -> "Controls":
        """Inverse of :meth:`as_array`."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape[-1:] != (CONTROL_DIM,):
            raise ValueError(f"Controls.from_array: last axis must be {CONTROL_DIM}, got {u.shape}")
        return cls(u[..., BANK_RAD], u[..., LOAD_FACTOR], u[..., THRUST_N])


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

def _state(x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1:] != (STATE_DIM,) or x.ndim > 2:
        raise ValueError(f"state must have shape [{STATE_DIM}] or [P, {STATE_DIM}], got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("state must be finite")
    if (x[..., AIRSPEED_MPS] < MIN_MODEL_AIRSPEED_MPS).any():
        raise ValueError(f"state airspeed must be >= {MIN_MODEL_AIRSPEED_MPS} m/s, "
                         f"got {x[..., AIRSPEED_MPS]}")
    if (np.abs(x[..., GAMMA_RAD]) >= np.pi / 2).any():
        raise ValueError(f"state flight-path angle must be in (-pi/2, pi/2), got {x[..., GAMMA_RAD]}")
    return x


def _finite(name: str, a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _airspeed(v) -> np.ndarray:
    v = _finite("airspeed_mps", v)
    if (v < MIN_MODEL_AIRSPEED_MPS).any():
        raise ValueError(f"airspeed_mps must be >= {MIN_MODEL_AIRSPEED_MPS} m/s, got {v}")
    return v


# --------------------------------------------------------------------------
# forces
# --------------------------------------------------------------------------

def lift_n(load_factor, params: PointMassParams) -> np.ndarray:
    """Lift L = n m g, newtons (definition of the load factor used in eq. (5), (8))."""
    return np.asarray(load_factor, dtype=np.float64) * params.mass_kg * params.gravity_mps2


def lift_coefficient(airspeed_mps, load_factor, params: PointMassParams) -> np.ndarray:
    """Aircraft lift coefficient C_L = n m g / (q S), dimensionless."""
    v = _airspeed(airspeed_mps)
    q = 0.5 * params.air_density_kgpm3 * v * v
    return lift_n(load_factor, params) / (q * params.wing_area_m2)


def drag_n(airspeed_mps, load_factor, params: PointMassParams) -> np.ndarray:
    """Drag D of the parabolic polar, newtons: ``q S (C_D0 + k C_L^2)``, C_L from n.

    Shapes broadcast (scalars or ``[P]``). Valid below the stall (C_L <= C_L,max);
    callers keep n inside the envelope with :func:`saturate_controls`.
    """
    v = _airspeed(airspeed_mps)
    return _drag_core(v, _finite("load_factor", load_factor), params)


def _drag_core(v, n, params: PointMassParams):
    """Drag polar without validation (floats or arrays): see :func:`drag_n`."""
    q_s = 0.5 * params.air_density_kgpm3 * v * v * params.wing_area_m2
    cl = n * params.mass_kg * params.gravity_mps2 / q_s
    return q_s * (params.cd0 + params.k_induced * cl * cl)


def path_rates_core(bank_rad, load_factor, thrust_n, airspeed_mps, gamma_rad, params: PointMassParams):
    """eq. (4), corrected eq. (5) and eq. (6) without validation: ``(V_dot, gamma_dot, chi_dot)``.

    V_dot = (T - D)/m - g sin(gamma); gamma_dot = g/V (n cos(phi) - cos(gamma));
    chi_dot = g n sin(phi) / (V cos(gamma)). Floats or arrays.
    """
    g = params.gravity_mps2
    v_dot = (thrust_n - _drag_core(airspeed_mps, load_factor, params)) / params.mass_kg - g * np.sin(gamma_rad)
    gamma_dot = g / airspeed_mps * (load_factor * np.cos(bank_rad) - np.cos(gamma_rad))
    chi_dot = g * load_factor * np.sin(bank_rad) / (airspeed_mps * np.cos(gamma_rad))
    return v_dot, gamma_dot, chi_dot


# --------------------------------------------------------------------------
# eq. (1)-(6)
# --------------------------------------------------------------------------

def position_rate(x) -> np.ndarray:
    """eq. (1)-(3): ENU velocity ``[..., 3]`` m/s = V [cos g cos chi, cos g sin chi, sin g]."""
    x = _state(x)
    v, g, c = x[..., AIRSPEED_MPS], x[..., GAMMA_RAD], x[..., CHI_RAD]
    return np.stack([v * np.cos(g) * np.cos(c), v * np.cos(g) * np.sin(c), v * np.sin(g)], axis=-1)


velocity_enu = position_rate


def airspeed_rate(x, u: Controls, params: PointMassParams) -> np.ndarray:
    """eq. (4): V_dot = (T - D)/m - g sin(gamma), m/s^2; D from the polar at n."""
    x = _state(x)
    return path_rates_core(u.bank_rad, u.load_factor, u.thrust_n, x[..., AIRSPEED_MPS], x[..., GAMMA_RAD],
                           params)[0]


def flight_path_rate(x, u: Controls, params: PointMassParams, *, paper: bool = False) -> np.ndarray:
    """eq. (5), corrected: gamma_dot = g/V (n cos(phi) - cos(gamma)), rad/s.

    ``paper=True`` evaluates the printed (misprinted, dimensionally wrong)
    ``g/V ((L - cos phi)/(g m) - cos gamma)`` with L = n m g newtons.
    """
    x = _state(x)
    v, gam = x[..., AIRSPEED_MPS], x[..., GAMMA_RAD]
    if paper:
        g = params.gravity_mps2
        lift = lift_n(u.load_factor, params)
        return g / v * ((lift - np.cos(u.bank_rad)) / (g * params.mass_kg) - np.cos(gam))
    return path_rates_core(u.bank_rad, u.load_factor, u.thrust_n, v, gam, params)[1]


def track_rate(x, u: Controls, params: PointMassParams) -> np.ndarray:
    """eq. (6): chi_dot = L sin(phi) / (m V cos(gamma)) = g n sin(phi) / (V cos(gamma)), rad/s."""
    x = _state(x)
    return path_rates_core(u.bank_rad, u.load_factor, u.thrust_n, x[..., AIRSPEED_MPS], x[..., GAMMA_RAD],
                           params)[2]


def state_derivative(t: float, x, u: Controls, params: PointMassParams, *,
                     paper: bool = False) -> np.ndarray:
    """Right-hand side of eq. (1)-(6): ``x_dot`` with the shape of ``x``.

    ``t`` (s) is unused (the model is autonomous) and kept for ODE-solver
    signatures. ``u`` broadcasts against the UAV axis of ``x``.
    """
    del t
    return _derivative_core(_state(x), u, params, paper)


def _derivative_core(x: np.ndarray, u: Controls, params: PointMassParams, paper: bool) -> np.ndarray:
    """eq. (1)-(6) on a validated state array (no checks; used inside :func:`rk4_step`)."""
    v, gam, chi = x[..., AIRSPEED_MPS], x[..., GAMMA_RAD], x[..., CHI_RAD]
    out = np.empty(np.broadcast_shapes(x.shape, np.shape(u.bank_rad) + (STATE_DIM,)))
    cg = np.cos(gam)
    out[..., X_M] = v * cg * np.cos(chi)
    out[..., Y_M] = v * cg * np.sin(chi)
    out[..., Z_M] = v * np.sin(gam)
    v_dot, gamma_dot, chi_dot = path_rates_core(u.bank_rad, u.load_factor, u.thrust_n, v, gam, params)
    if paper:
        g = params.gravity_mps2
        gamma_dot = g / v * ((lift_n(u.load_factor, params) - np.cos(u.bank_rad)) / (g * params.mass_kg)
                             - np.cos(gam))
    out[..., AIRSPEED_MPS] = v_dot
    out[..., GAMMA_RAD] = gamma_dot
    out[..., CHI_RAD] = chi_dot
    return out


def rk4_step(x, u: Controls, dt_s: float, params: PointMassParams, *, t: float = 0.0,
             paper: bool = False) -> np.ndarray:
    """One classical Runge-Kutta 4 step of eq. (1)-(6) with controls held over ``dt_s``.

    The track angle is wrapped to (-pi, pi] after the step. Raises ``ValueError``
    if ``dt_s`` is not finite and > 0 or the state (before or after the step)
    leaves the model's domain (airspeed >= 1 m/s, |gamma| < pi/2, finite).
    """
    del t
    dt = float(dt_s)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
    x = _state(x)
    k1 = _derivative_core(x, u, params, paper)
    k2 = _derivative_core(x + dt / 2 * k1, u, params, paper)
    k3 = _derivative_core(x + dt / 2 * k2, u, params, paper)
    k4 = _derivative_core(x + dt * k3, u, params, paper)
    xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    xn[..., CHI_RAD] = np.angle(np.exp(1j * xn[..., CHI_RAD]))
    return _state(xn)


def state_from_velocity(position_enu_m, velocity_enu_mps, *, paper: bool = False) -> np.ndarray:
    """ENU position ``[..., 3]`` m and velocity ``[..., 3]`` m/s -> state ``[..., 6]``.

    chi = atan2(v_y, v_x); gamma = atan2(v_z, |v_h|) (default; equals arcsin(v_z/V)).
    ``paper=True`` uses the paper's printed gamma = arctan(v_z / V).
    """
    p = _finite("position_enu_m", position_enu_m)
    v = _finite("velocity_enu_mps", velocity_enu_mps)
    if p.shape[-1:] != (3,) or v.shape[-1:] != (3,):
        raise ValueError(f"position/velocity must have last axis 3, got {p.shape}, {v.shape}")
    speed = np.linalg.norm(v, axis=-1)
    if np.any(speed < MIN_MODEL_AIRSPEED_MPS):
        raise ValueError(f"speed must be >= {MIN_MODEL_AIRSPEED_MPS} m/s, got {speed}")
    vh = np.hypot(v[..., 0], v[..., 1])
    gam = np.arctan(v[..., 2] / speed) if paper else np.arctan2(v[..., 2], vh)
    chi = np.arctan2(v[..., 1], v[..., 0])
    shape = np.broadcast_shapes(p.shape, v.shape)
    x = np.empty(shape[:-1] + (STATE_DIM,))
    x[..., POSITION] = p
    x[..., AIRSPEED_MPS] = speed
    x[..., GAMMA_RAD] = gam
    x[..., CHI_RAD] = chi
    return x


# --------------------------------------------------------------------------
# eq. (7)-(9) and their inverse
# --------------------------------------------------------------------------

def _frame_terms_core(ax, ay, az, gam, chi, g):
    """(lateral, vertical, tangential) terms of eq. (7)-(9), no validation (floats or arrays)."""
    cc, sc, cg, sg = np.cos(chi), np.sin(chi), np.cos(gam), np.sin(gam)
    horiz = ax * cc + ay * sc                   # along-track horizontal
    lateral = ay * cc - ax * sc                 # numerator of eq. (7)
    vertical = cg * (az + g) - sg * horiz       # denominator of eq. (7)
    tangential = sg * (az + g) + cg * horiz     # bracket of eq. (9)
    return lateral, vertical, tangential


def accel_to_controls_core(ax, ay, az, airspeed_mps, gamma_rad, chi_rad, params: PointMassParams, *,
                           paper: bool = False):
    """eq. (7)-(9) without input validation: returns ``(phi, n, T)`` (floats or arrays).

    The computation of :func:`accel_to_controls`, for callers that validated
    their inputs already (per-step loops); same formulas, same results.
    """
    g = params.gravity_mps2
    lat, vert, tang = _frame_terms_core(ax, ay, az, gamma_rad, chi_rad, g)
    if paper:
        with np.errstate(divide="ignore", invalid="ignore"):
            phi = np.arctan(np.divide(lat, vert))
        phi = np.where(vert == 0.0, np.sign(lat) * np.pi / 2, phi)
        cphi = np.cos(phi)
        with np.errstate(divide="ignore", invalid="ignore"):
            n = np.where(cphi > 1e-12, vert / (g * cphi), np.abs(lat) / g)
    else:
        phi = np.arctan2(lat, vert)
        n = np.hypot(lat, vert) / g
    thrust = params.mass_kg * tang + _drag_core(airspeed_mps, n, params)
    return phi, n, thrust


def controls_to_accel_core(bank_rad, load_factor, thrust_n, airspeed_mps, gamma_rad, chi_rad,
                           params: PointMassParams):
    """Inverse of eq. (7)-(9) without validation: returns ``(a_x, a_y, a_z)`` (floats or arrays)."""
    v_dot, gamma_dot, chi_dot = path_rates_core(bank_rad, load_factor, thrust_n, airspeed_mps, gamma_rad, params)
    tangential = v_dot
    normal = airspeed_mps * gamma_dot                      # = g (n cos(phi) - cos(gamma))
    lateral = airspeed_mps * np.cos(gamma_rad) * chi_dot   # = g n sin(phi)
    cg, sg, cc, sc = np.cos(gamma_rad), np.sin(gamma_rad), np.cos(chi_rad), np.sin(chi_rad)
    ax = tangential * cg * cc - normal * sg * cc - lateral * sc
    ay = tangential * cg * sc - normal * sg * sc + lateral * cc
    az = tangential * sg + normal * cg
    return ax, ay, az


def saturate_controls_core(bank_rad, load_factor, thrust_n, airspeed_mps, envelope):
    """:func:`saturate_controls` without validation: returns ``(phi, n, T)`` (floats or arrays)."""
    bank = np.minimum(np.maximum(bank_rad, -envelope.max_bank_rad), envelope.max_bank_rad)
    n_hi = np.maximum(np.minimum(envelope.max_load_factor, envelope.stall_load_factor_at(airspeed_mps)),
                      envelope.min_load_factor)
    n = np.minimum(np.maximum(load_factor, envelope.min_load_factor), n_hi)
    t = np.minimum(np.maximum(thrust_n, 0.0), envelope.max_thrust_at(airspeed_mps))
    return bank, n, t


def accel_to_controls(accel_enu_mps2, airspeed_mps, gamma_rad, chi_rad, params: PointMassParams, *,
                      paper: bool = False) -> Controls:
    """eq. (7)-(9): ENU acceleration command -> (bank, load factor, thrust).

    Inputs: ``accel_enu_mps2`` ``[3]`` or ``[P, 3]`` (m/s^2, ENU), current
    ``airspeed_mps``, ``gamma_rad``, ``chi_rad`` (scalars or ``[P]``).

    * eq. (7) phi = atan2(a_y cos chi - a_x sin chi, cos g (a_z + g) - sin g (a_x cos chi + a_y sin chi))
      (``paper=True``: the printed arctan of the ratio).
    * eq. (8) n = [cos g (a_z+g) - sin g (...)] / (g cos phi); with atan2 this is
      the non-negative ``hypot(lateral, vertical) / g``.
    * eq. (9) T = m [sin g (a_z + g) + cos g (...)] + D, D from the polar at (V, n).

    No limits are applied: feed the result to :func:`saturate_controls`.
    """
    a = _finite("accel_enu_mps2", accel_enu_mps2)
    if a.shape[-1:] != (3,):
        raise ValueError(f"accel_enu_mps2 must have last axis 3, got {a.shape}")
    v = _airspeed(airspeed_mps)
    gam = _finite("gamma_rad", gamma_rad)
    chi = _finite("chi_rad", chi_rad)
    phi, n, thrust = accel_to_controls_core(a[..., 0], a[..., 1], a[..., 2], v, gam, chi, params,
                                            paper=paper)
    return Controls(phi, n, thrust)


def controls_to_accel(u: Controls, airspeed_mps, gamma_rad, chi_rad,
                      params: PointMassParams) -> np.ndarray:
    """Inverse of eq. (7)-(9): the ENU acceleration ``[..., 3]`` m/s^2 the controls produce.

    a = V_dot e_V + V gamma_dot e_gamma + V cos(gamma) chi_dot e_chi with eq. (4)-(6)
    (corrected eq. (5)), e_V = [cg cc, cg sc, sg], e_gamma = [-sg cc, -sg sc, cg],
    e_chi = [-sc, cc, 0]. Use it to see what a saturated command achieves.
    """
    v = _airspeed(airspeed_mps)
    gam = _finite("gamma_rad", gamma_rad)
    chi = _finite("chi_rad", chi_rad)
    ax, ay, az = controls_to_accel_core(u.bank_rad, u.load_factor, u.thrust_n, v, gam, chi, params)
    return np.stack(np.broadcast_arrays(ax, ay, az), axis=-1)


def saturate_controls(u: Controls, airspeed_mps, envelope) -> Controls:
    """Clip controls to the aircraft envelope (box limits, each input independently).

    * |bank| <= ``envelope.max_bank_rad``
    * ``envelope.min_load_factor`` <= n <= min(``envelope.max_load_factor``,
      C_L,max q S / (m g)) (structural and stall limit at the current airspeed;
      the stall limit is never allowed below ``min_load_factor``)
    * 0 <= T <= ``envelope.max_thrust_at(V)`` (full-throttle propeller thrust)

    ``envelope`` is a :class:`companion.envelope.AircraftEnvelope`. Compare with
    :func:`controls_to_accel` to see which part of a command is achievable.
    """
    v = _airspeed(airspeed_mps)
    return Controls(*saturate_controls_core(u.bank_rad, u.load_factor, u.thrust_n, v, envelope))
