"""``fixedwing`` dynamics of the AWPF environment: eq. (1)-(9) point mass inside the aircraft envelope.

Each 0.1 s guidance cycle (the companion's rate):

1. the policy's commanded velocity ``v_cmd`` (ENU m/s) is saturated to the envelope: climb
   rate in ``[-max_sink_rate, max_climb_rate]``, speed in ``[min_airspeed, max_airspeed]``
   (the horizontal part is rescaled, the vertical part kept); below the minimum airspeed
   (+1 m/s) the climb command is capped at a descent proportional to the deficit
   (underspeed protection, as an autopilot's TECS does);
2. a first-order velocity loop (:func:`velocity_loop_accel`, time constant
   ``VEL_LOOP_TAU_S``) turns it into an acceleration command (ENU m/s^2);
3. eq. (7)-(9) (:func:`companion.kinetics.accel_to_controls`) give bank, load factor and
   thrust, which :func:`companion.kinetics.saturate_controls` clips to the bank,
   load-factor (structural and stall) and thrust limits of
   :func:`companion.envelope.load_envelope`;
4. eq. (1)-(6) are integrated with RK4 over the cycle with the saturated controls.

Counters (per episode, reset on ``reset``): ``commands``, ``saturations`` (any stage clipped),
``velocity_saturations`` (stage 1), ``control_saturations`` (stage 3), and the extreme
applied controls and airspeeds, so the "never outside the envelope" claim is measured.
"""

from __future__ import annotations

import numpy as np

from companion import kinetics as K
from companion.envelope import load_envelope
from companion.awpf import paths as P
from companion.constants import VEL_LOOP_TAU_S  # the velocity loop's default tau, s (re-exported)

#: Underspeed protection: below min airspeed + margin the climb command is capped at -gain * deficit.
UNDERSPEED_MARGIN_MPS: float = 1.0
UNDERSPEED_GAIN: float = 1.0
#: Margin kept from the airspeed band by the training leader paths, m/s.
LEADER_SPEED_MARGIN_MPS: float = 3.0


def level_priority_bank_limit(u: K.Controls, airspeed_mps, envelope, params) -> K.Controls:
    """Clip the bank first and keep the vertical lift ``n cos(phi)`` of the eq. (7)-(8) command.

    :func:`companion.kinetics.saturate_controls` clips bank and load factor independently: a
    saturated turn (bank clipped to 45 deg with n kept at 2.5) then has ``n cos(phi) = 1.8``
    and climbs steeply, bleeding airspeed (measured: 25 -> 12.5 m/s in 5 s under random
    commands). Here the lateral part is sacrificed instead: ``n' = n cos(phi)/cos(phi_sat)``,
    the thrust keeps eq. (9)'s tangential term with the drag of ``n'``; the result then goes
    through ``saturate_controls`` for the load-factor, stall and thrust limits.
    """
    bank = np.clip(u.bank_rad, -envelope.max_bank_rad, envelope.max_bank_rad)
    n = u.load_factor * np.cos(u.bank_rad) / np.cos(bank)
    n = np.where(np.abs(u.bank_rad) > envelope.max_bank_rad, np.maximum(n, 0.0), u.load_factor)
    thrust = u.thrust_n - K.drag_n(airspeed_mps, u.load_factor, params) + K.drag_n(airspeed_mps, n, params)
    return K.Controls(bank, n, thrust)


def velocity_loop_accel(v_cmd_enu_mps: np.ndarray, vel_enu_mps: np.ndarray, tau_s: float = VEL_LOOP_TAU_S) -> np.ndarray:
    """First-order velocity loop in speed, track and flight-path angle: ``[P, 3]`` ENU m/s -> ``[P, 3]`` m/s^2.

    ``a = (V_c - V)/tau e_V + V cos(gamma) clip(dchi, +-pi/2)/tau e_chi + V (gamma_c - gamma)/tau e_gamma``
    with ``e_V, e_gamma, e_chi`` the velocity, flight-path-normal and horizontal-lateral unit vectors
    (as in :func:`companion.kinetics.controls_to_accel`) and ``dchi`` the wrapped track error.
    To first order in small errors this is ``(v_c - v)/tau``; for a command behind the aircraft it
    turns at the full rate instead of braking (a fixed wing turns, it cannot stop).
    """
    v = np.asarray(vel_enu_mps, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(v_cmd_enu_mps, dtype=np.float64).reshape(-1, 3)
    V = np.linalg.norm(v, axis=1)
    C = np.linalg.norm(c, axis=1)
    chi = np.arctan2(v[:, 1], v[:, 0])
    gam = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
    chi_c = np.where(np.hypot(c[:, 0], c[:, 1]) > 1e-9, np.arctan2(c[:, 1], c[:, 0]), chi)
    gam_c = np.arctan2(c[:, 2], np.hypot(c[:, 0], c[:, 1]))
    dchi = np.clip(np.angle(np.exp(1j * (chi_c - chi))), -np.pi / 2, np.pi / 2)
    cg, sg, cc, sc = np.cos(gam), np.sin(gam), np.cos(chi), np.sin(chi)
    e_v = np.stack([cg * cc, cg * sc, sg], axis=1)
    e_g = np.stack([-sg * cc, -sg * sc, cg], axis=1)
    e_c = np.stack([-sc, cc, np.zeros_like(sc)], axis=1)
    a_t = (C - V) / tau_s
    a_lat = V * cg * dchi / tau_s
    a_n = V * (gam_c - gam) / tau_s
    return a_t[:, None] * e_v + a_lat[:, None] * e_c + a_n[:, None] * e_g


class FixedWingDynamics:
    """Vectorised over UAVs; ``pos`` ``[P, 3]`` ENU m, ``vel`` ``[P, 3]`` ENU m/s."""

    dt_s = 0.1

    def __init__(self, envelope=None) -> None:
        self.env = envelope if envelope is not None else load_envelope()
        self.params = K.PointMassParams.from_envelope(self.env)
        self.max_speed_mps = float(self.env.max_airspeed_mps)
        self.min_speed_mps = float(self.env.min_airspeed_mps)
        #: velocity-loop time constant, s (the disturbed training env draws it per episode)
        self.loop_tau_s = VEL_LOOP_TAU_S
        self._reset_counters()

    def _reset_counters(self) -> None:
        self.commands = 0
        self.saturations = 0
        self.velocity_saturations = 0
        self.control_saturations = 0
        self.max_abs_bank_rad = 0.0
        self.max_load_factor = 0.0
        self.min_load_factor = np.inf
        self.max_thrust_n = 0.0
        self.min_airspeed_mps = np.inf
        self.max_airspeed_mps = 0.0

    def reset(self, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray) -> None:
        pos = np.asarray(pos_enu_m, dtype=np.float64).reshape(-1, 3)
        vel = np.asarray(vel_enu_mps, dtype=np.float64).reshape(-1, 3)
        self.x = K.state_from_velocity(pos, vel)
        self._reset_counters()

    @property
    def pos(self) -> np.ndarray:
        return self.x[:, K.POSITION]

    @property
    def vel(self) -> np.ndarray:
        return K.velocity_enu(self.x)

    def saturate_velocity(self, v_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stage 1: ``[P, 3]`` commanded velocity -> (saturated ``[P, 3]``, clipped flags ``[P]``)."""
        v = np.array(v_cmd, dtype=np.float64).reshape(-1, 3)
        vz = np.clip(v[:, 2], -self.env.max_sink_rate_mps, self.env.max_climb_rate_mps)
        # underspeed protection (energy priority, as TECS): below min airspeed trade height for speed
        deficit = np.maximum(self.min_speed_mps + UNDERSPEED_MARGIN_MPS - self.x[:, K.AIRSPEED_MPS], 0.0)
        vz = np.where(deficit > 0, np.minimum(vz, np.maximum(-UNDERSPEED_GAIN * deficit, -self.env.max_sink_rate_mps)), vz)
        speed = np.linalg.norm(np.stack([v[:, 0], v[:, 1], vz], axis=1), axis=1)
        target = np.clip(speed, self.min_speed_mps, self.max_speed_mps)
        vh = np.hypot(v[:, 0], v[:, 1])
        want_h = np.sqrt(np.maximum(target**2 - vz**2, 0.0))
        # direction of the horizontal part; a zero horizontal command keeps the current track
        chi = np.where(vh > 1e-9, np.arctan2(v[:, 1], v[:, 0]), self.x[:, K.CHI_RAD])
        out = np.stack([want_h * np.cos(chi), want_h * np.sin(chi), vz], axis=1)
        clipped = np.linalg.norm(out - v, axis=1) > 1e-6
        return out, clipped

    def step(self, v_cmd_enu_mps: np.ndarray) -> None:
        v_sat, vclip = self.saturate_velocity(v_cmd_enu_mps)
        accel = velocity_loop_accel(v_sat, self.vel, self.loop_tau_s)
        V, gam, chi = self.x[:, K.AIRSPEED_MPS], self.x[:, K.GAMMA_RAD], self.x[:, K.CHI_RAD]
        raw = K.accel_to_controls(accel, V, gam, chi, self.params)
        u = K.saturate_controls(level_priority_bank_limit(raw, V, self.env, self.params), V, self.env)
        cclip = np.any(np.abs(raw.as_array() - u.as_array()) > 1e-9, axis=-1)
        self.commands += V.size
        self.velocity_saturations += int(np.sum(vclip))
        self.control_saturations += int(np.sum(cclip))
        self.saturations += int(np.sum(vclip | cclip))
        self.max_abs_bank_rad = max(self.max_abs_bank_rad, float(np.max(np.abs(u.bank_rad))))
        self.max_load_factor = max(self.max_load_factor, float(np.max(u.load_factor)))
        self.min_load_factor = min(self.min_load_factor, float(np.min(u.load_factor)))
        self.max_thrust_n = max(self.max_thrust_n, float(np.max(u.thrust_n)))
        self.x = K.rk4_step(self.x, u, self.dt_s, self.params)
        self.x[:, K.GAMMA_RAD] = np.clip(self.x[:, K.GAMMA_RAD], -1.2, 1.2)
        self.min_airspeed_mps = min(self.min_airspeed_mps, float(np.min(self.x[:, K.AIRSPEED_MPS])))
        self.max_airspeed_mps = max(self.max_airspeed_mps, float(np.max(self.x[:, K.AIRSPEED_MPS])))

    def leader_speed_range(self) -> tuple[float, float]:
        """Leader speeds that keep every formation slot inside the airspeed band with a margin, m/s."""
        return (self.min_speed_mps + LEADER_SPEED_MARGIN_MPS, self.max_speed_mps - 2 * LEADER_SPEED_MARGIN_MPS)

    def training_start(self, rng: np.random.Generator, duration_s: float, options: dict):
        """(path, start position, start velocity) of a training / evaluation episode.

        The UAV starts airborne at
        cruise airspeed 30-120 m from the leader, 0-10 m below it, its track within +-60 deg of
        the leader's. Options ``path``, ``start_enu_m``, ``start_vel_enu_mps`` override; ``headings``
        (``any``, default: :func:`paths.random_path_any_heading`; ``outward``: the leader starts near
        Section VI-A's ``[100, 100, 50]`` m heading within +-60 deg of radially outward).
        """
        path = options.get("path")
        if path is None and options.get("headings", "any") == "any":
            path = P.random_path_any_heading(rng, duration_s, self.leader_speed_range(), max_lat_accel_mps2=0.6,
                                             max_gamma_rad=0.05)
        elif path is None:
            start_leader = np.array(P.PAPER_LEADER_START_ENU_M) + rng.uniform(-20, 20, 3)
            path = P.random_path(rng, duration_s, start_leader, self.leader_speed_range(),
                                 max_lat_accel_mps2=0.6, max_gamma_rad=0.05)
        p0 = path.position(0.0)
        v0 = path.velocity(0.0)
        start = options.get("start_enu_m")
        start_vel = options.get("start_vel_enu_mps")
        if start is None and options.get("near_start"):
            # following-phase start: within +-15 m of the VFT, flying with the leader
            beta = float(options["beta_rad"])
            start = P.vft_positions(p0, beta, P.FORMATION_RADIUS_M)[0] + rng.uniform(-15, 15, 3)
            if start_vel is None:
                start_vel = v0 + rng.normal(0.0, 1.0, 3)
        if start is None:
            d = rng.uniform(30, 120)
            az = rng.uniform(-np.pi, np.pi)
            start = p0 + np.array([d * np.cos(az), d * np.sin(az), -rng.uniform(0, 10)])
        if start_vel is None:
            chi = np.arctan2(v0[1], v0[0]) + rng.uniform(-np.pi / 3, np.pi / 3)
            c = self.env.cruise_airspeed_mps
            start_vel = np.array([c * np.cos(chi), c * np.sin(chi), 0.0])
        return path, start, start_vel
