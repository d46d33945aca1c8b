"""Stage 5 (actuate): one UAV's velocity command -> acceleration (fixed-wing velocity loop,
eq. 7-9 input) -> the SET_ATTITUDE_TARGET fields an autopilot accepts.

Pure apart from the tracker's integrated flight-path reference (explicit state, one object per
UAV). The companion process calls :meth:`Actuator.update` every cycle.
"""

from __future__ import annotations

import numpy as np

from companion import kinetics as K
from companion.awpf.fixedwing import VEL_LOOP_TAU_S, FixedWingDynamics, velocity_loop_accel
from companion.guidance.wind import WindEstimator
from companion.setpoint import AccelSetpointTracker, AttitudeSetpoint


def model_velocity(vel_enu_mps) -> np.ndarray:
    """``[3]`` ENU m/s: ``vel_enu_mps``, raised to :data:`companion.kinetics.MIN_MODEL_AIRSPEED_MPS`
    along its direction (east if it has none) when slower. The fixed-wing model is undefined below
    that speed (an aircraft on the ground after an impact, or disarmed and stopped): the companion
    evaluates its setpoint at the model's minimum instead of dying of a ValueError (issue 13 row 1:
    ``speed must be >= 1.0 m/s`` killed the companion of a disarmed UAV after it reached the ground).
    A released companion sends nothing anyway; the recorded velocity is the measured one."""
    v = np.asarray(vel_enu_mps, dtype=np.float64)
    speed = float(np.linalg.norm(v))
    if speed >= K.MIN_MODEL_AIRSPEED_MPS:
        return v
    u = v / speed if speed > 1e-9 else np.array([1.0, 0.0, 0.0])
    return u * (K.MIN_MODEL_AIRSPEED_MPS * (1.0 + 1e-9))     # its norm never rounds below the minimum


class Actuator:
    """Velocity command -> acceleration -> attitude setpoint, for one fixed-wing UAV."""

    def __init__(self, vel_loop_tau_s: float = VEL_LOOP_TAU_S) -> None:
        self.vel_loop_tau_s = float(vel_loop_tau_s)     #: the velocity loop's time constant, s
        self._dyn = FixedWingDynamics()
        self.tracker = AccelSetpointTracker()
        self.wind = WindEstimator()
        self.wind_enu_mps = np.zeros(3)

    def accel(self, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray, v_cmd_enu_mps: np.ndarray) -> np.ndarray:
        """``[3]`` ENU m/s^2: the fixed-wing training dynamics' velocity saturation (speed band,
        climb / sink limits, underspeed protection) and first-order velocity loop. The aircraft is
        a fixed wing whatever dynamics the follower was trained for (a kinematic (v_cmd - v)/dt
        would saturate every setpoint)."""
        pos = np.asarray(pos_enu_m, dtype=np.float64)[None, :]
        vel = model_velocity(vel_enu_mps)[None, :]
        self._dyn.x = np.asarray(K.state_from_velocity(pos, vel), dtype=np.float64)
        v_sat, _ = self._dyn.saturate_velocity(np.asarray(v_cmd_enu_mps, dtype=np.float64)[None, :])
        return velocity_loop_accel(v_sat, vel, self.vel_loop_tau_s)[0]

    def update(self, time_s: float, pos_enu_m, vel_enu_mps, yaw_rad: float,
               v_cmd_enu_mps, airspeed_mps: float | None = None) -> tuple[np.ndarray, AttitudeSetpoint]:
        """``(accel [3] ENU m/s^2, setpoint)`` of one cycle. ``vel_enu_mps`` / ``v_cmd_enu_mps``: ground
        velocities; with ``airspeed_mps`` (VFR_HUD, true airspeed) the wind estimate
        (:mod:`companion.guidance.wind`) turns both into air velocities, so the speed band, the velocity
        loop and the setpoint's angle of attack and thrust work in airspeed (the acceleration is the
        same in both frames in a steady wind). Without it, or in calm air (gated), the wind is zero."""
        w = self.wind.update(time_s, vel_enu_mps, airspeed_mps, yaw_rad) if airspeed_mps is not None else np.zeros(3)
        self.wind_enu_mps = w
        v_air = np.asarray(vel_enu_mps, dtype=np.float64) - w
        a = self.accel(pos_enu_m, v_air, np.asarray(v_cmd_enu_mps, dtype=np.float64) - w)
        return a, self.tracker.update(time_s, a, model_velocity(v_air), yaw_rad)
