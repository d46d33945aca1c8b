"""A small kinematic stand-in for the JSBSim flight model (tests, protocol work).

Point mass at constant airspeed with first-order roll and flight-path responses
and coordinated turns; it implements the :class:`sitl.autopilot.FlightModel`
protocol so that the autopilot process and its lockstep/MAVLink tests run
without JSBSim. It is NOT the aircraft model (see ``sitl/jsbsim_sim.py``).
"""

from __future__ import annotations

import math

import numpy as np

from companion.constants import GRAVITY_MPS2
from sitl.l1_guidance import l1_roll_target
from sitl.mavlink_surface import NavTarget, VehicleState

#: Time constants of the fake's attitude responses, s.
ROLL_TAU_S: float = 0.3
PITCH_TAU_S: float = 0.5


class KinematicFlight:
    """Deterministic point-mass flight model (ENU, SI). ``seed`` is accepted and unused."""

    def __init__(self, position_enu_m=(0.0, 0.0, 100.0), heading_rad: float = 0.0,
                 airspeed_mps: float = 20.0, dt_s: float = 1.0 / 120.0, seed: int = 0) -> None:
        if not (dt_s > 0 and airspeed_mps > 0):
            raise ValueError(f"dt_s ({dt_s}) and airspeed_mps ({airspeed_mps}) must be > 0")
        self.dt_s = float(dt_s)
        self.p = np.asarray(position_enu_m, dtype=float).copy()
        if self.p.shape != (3,) or not np.all(np.isfinite(self.p)):
            raise ValueError(f"position_enu_m must be 3 finite values, got {position_enu_m}")
        self.psi = float(heading_rad)  # NED heading
        self.V = float(airspeed_mps)
        self.roll = 0.0
        self.pitch = 0.0
        self.p_rate = 0.0
        self.q_rate = 0.0
        self.throttle = 0.0
        self.steps = 0

    # simple guidance for the non-attitude targets
    def _guidance(self, t: NavTarget) -> tuple[float, float, float]:
        if t.kind == "attitude":
            return t.roll_rad, t.pitch_rad, t.throttle
        if t.kind == "manual":
            return 0.0, 0.0, t.throttle
        pitch = max(-0.3, min(0.3, 0.05 * (t.alt_m - self.p[2])))
        if t.kind == "level":
            return 0.0, pitch, 0.5
        if t.kind == "waypoint":
            v = (self.V * math.sin(self.psi), self.V * math.cos(self.psi))
            return l1_roll_target(self.p, v, t.track_from_enu_m, t.center_enu_m), pitch, 0.5
        # loiter, clockwise seen from above
        dx, dy = self.p[0] - t.center_enu_m[0], self.p[1] - t.center_enu_m[1]
        r = math.hypot(dx, dy)
        if r < 1e-6:
            dx, r = 1.0, 1.0
        radial_err = r - t.radius_m
        # clockwise tangent in ENU: (dy, -dx)/r; aim inwards when outside
        k = math.atan(radial_err / max(t.radius_m, 1.0))
        tx, ty = dy / r, -dx / r
        ux, uy = -dx / r, -dy / r
        desx, desy = math.cos(k) * tx + math.sin(k) * ux, math.cos(k) * ty + math.sin(k) * uy
        psi_des = math.atan2(desx, desy)
        err = (psi_des - self.psi + math.pi) % (2 * math.pi) - math.pi
        ff = math.atan(self.V ** 2 / (GRAVITY_MPS2 * max(t.radius_m, 1.0)))
        roll = max(-0.78, min(0.78, ff * (1.0 if r > 0.5 * t.radius_m else 0.0) + 1.5 * err))
        return roll, pitch, 0.5

    def step(self, target: NavTarget) -> None:
        roll_c, pitch_c, thr = self._guidance(target)
        dt = self.dt_s
        new_roll = self.roll + (roll_c - self.roll) * dt / ROLL_TAU_S
        new_pitch = self.pitch + (pitch_c - self.pitch) * dt / PITCH_TAU_S
        self.p_rate = (new_roll - self.roll) / dt
        self.q_rate = (new_pitch - self.pitch) / dt
        self.roll, self.pitch = new_roll, new_pitch
        self.throttle = thr if target.armed else 0.0
        psi_dot = GRAVITY_MPS2 * math.tan(self.roll) / self.V
        self.psi = (self.psi + psi_dot * dt) % (2 * math.pi)
        gamma = self.pitch
        vh = self.V * math.cos(gamma)
        self.p += dt * np.array([vh * math.sin(self.psi), vh * math.cos(self.psi), self.V * math.sin(gamma)])
        self.steps += 1

    def state(self) -> VehicleState:
        gamma = self.pitch
        vh = self.V * math.cos(gamma)
        v = np.array([vh * math.sin(self.psi), vh * math.cos(self.psi), self.V * math.sin(gamma)])
        return VehicleState(self.p.copy(), v, self.roll, self.pitch, self.psi, self.p_rate, self.q_rate,
                            GRAVITY_MPS2 * math.tan(self.roll) / self.V, self.V, self.throttle)
