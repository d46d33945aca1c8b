"""JSBSim flight model of the autopilot process: :class:`sitl.jsbsim_sim.JsbsimSim`
plus the inner loops of :mod:`sitl.control`, behind the :class:`sitl.autopilot.FlightModel` protocol.

NavTarget kinds (from :class:`sitl.mavlink_surface.AutopilotSurface`) map to:

* ``attitude`` (GUIDED setpoint): AttitudeController(roll, pitch, throttle)
* ``level`` (FBWA, no sticks): SpeedHeightController(alt, airspeed) -> pitch, throttle; roll 0
* ``loiter`` (LOITER, RTL, GUIDED before/after setpoints): loiter_guidance (clockwise, like
  ArduPlane) -> roll; SpeedHeightController -> pitch, throttle
* ``manual``: surfaces at trim, throttle as given

Disarmed: throttle 0, the loops still fly. The speed/height integrators are
reset whenever the target kind changes (no stale integrator after a GUIDED phase).
The attitude-loop gains are MAVLink parameters (ArduPlane names RLL2SRV_*, PTCH2SRV_*).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion import frames
from companion.constants import FT_TO_M
from companion.envelope import load_envelope
from sitl import control
from sitl.l1_guidance import l1_roll_target
from sitl.jsbsim_sim import GeodeticOrigin, InitialCondition, JsbsimSim, SimState
from sitl.mavlink_surface import NavTarget, VehicleState, fast_vehicle_state
from sitl.params import ParamSpec, ParamTable

#: MAVLink parameter -> AttitudeGains field.
GAIN_PARAMS: dict[str, str] = {
    "RLL2SRV_P": "roll_kp",
    "RLL2SRV_I": "roll_ki",
    "RLL2SRV_D": "roll_kd",
    "PTCH2SRV_P": "pitch_kp",
    "PTCH2SRV_I": "pitch_ki",
    "PTCH2SRV_D": "pitch_kd",
    "YAW2SRV_SLIP": "yaw_k_beta",
}

#: Loiter direction: -1 clockwise seen from above (ArduPlane's default).
LOITER_DIRECTION: int = -1

#: The navigation loops (loiter guidance, speed/height) run every NAV_DECIMATION
#: physics steps (40 Hz at 120 Hz; ArduPlane runs navigation and TECS at 10-50 Hz),
#: the attitude loop every step.
NAV_DECIMATION: int = 3


_LEAN_PROPS = ("position/lat-geod-deg", "position/long-gc-deg", "position/h-sl-meters",
               "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
               "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
               "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
               "velocities/vt-fps", "aero/beta-rad", "fcs/throttle-cmd-norm")
_CONTROL_PROPS = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
                  "fcs/throttle-cmd-norm")


class JsbsimFlight:
    """One JSBSim aircraft with its inner loops (see module doc)."""

    def __init__(self, position_enu_m, heading_rad: float, airspeed_mps: float, dt_s: float, seed: int = 0,
                 params: ParamTable | None = None, origin: tuple[float, float, float] | None = None) -> None:
        self.seed = int(seed)  # the model has no stochastic element yet; kept for the CLI contract
        org = GeodeticOrigin(*origin) if origin is not None else None
        kw = {"origin": org} if org is not None else {}
        self.sim = JsbsimSim(rate_hz=1.0 / dt_s, **kw)
        self.dt_s = self.sim.dt_s
        self.sim.reset(InitialCondition.from_heading(tuple(position_enu_m), heading_rad, airspeed_mps))
        trim = self.sim.trim
        gains = control.AttitudeGains()
        if params is not None:
            for pname, field in GAIN_PARAMS.items():
                if pname not in params:
                    default = float(getattr(gains, field))
                    params.add(ParamSpec(pname, default, 0.0, max(10.0, 10 * default), "",
                                         f"attitude loop gain {field} (sitl.control.AttitudeGains)"))
                gains = dataclasses.replace(gains, **{field: params.get(pname)})
            params.on_change(self._on_param)
        # airspeed-scheduled elevator and propeller-torque feed-forwards about the reset trim
        env = load_envelope()
        self.att = control.AttitudeController(gains, self.dt_s, trim_alpha_fn=env.trim_alpha_at,
                                              trim_airspeed_mps=float(airspeed_mps), trim_throttle=trim.throttle)
        self.speed_height = control.SpeedHeightController(trim.throttle, trim.pitch_rad,
                                                          dt_s=self.dt_s * NAV_DECIMATION)
        self._kind: str | None = None
        self._nav_count = 0
        self._nav_out = (0.0, trim.pitch_rad, trim.throttle)
        pm = self.sim.fdm.get_property_manager()
        self._nodes = [pm.get_node(n) for n in _LEAN_PROPS]
        self._ctl_nodes = [pm.get_node(n) for n in _CONTROL_PROPS]
        # bound getters / setters and the origin's tangent-plane factors, once (issue 16: per-step cost)
        self._getters = tuple(n.get_double_value for n in self._nodes)
        self._setters = tuple(n.set_double_value for n in self._ctl_nodes)
        self._step_once = self.sim.step_once
        o = self.sim.origin
        self._origin = (o.lat_deg, o.lon_deg, o.alt_m)
        self._r_n, self._r_e, self._cos_lat0 = frames.tangent_plane_factors(o.lat_deg)
        self._lean = self._read()

    def _read(self) -> VehicleState:
        """The per-step state straight from JSBSim property nodes.

        The same properties :meth:`JsbsimSim.state` reads (a unit test checks they
        agree); building the full :class:`SimState` every step would cost more than
        the physics step itself. One record serves the loops and the MAVLink surface.
        """
        (lat, lon, alt, vn, ve, vd, phi, theta, psi, p, q, r, vt, beta, thr) = [g() for g in self._getters]
        lat0, lon0, alt0 = self._origin
        # frames.geodetic_to_enu inlined, the same operations in the same order (bitwise equal, unit-tested)
        pos = np.array([math.radians(lon - lon0) * self._r_e * self._cos_lat0, math.radians(lat - lat0) * self._r_n,
                        alt - alt0])
        return fast_vehicle_state(pos, np.array([ve * FT_TO_M, vn * FT_TO_M, -vd * FT_TO_M]),
                                  phi, theta, psi, p, q, r, vt * FT_TO_M, thr, beta)

    def _on_param(self, name: str, value: float) -> None:
        field = GAIN_PARAMS.get(name)
        if field is not None:
            self.att.gains = dataclasses.replace(self.att.gains, **{field: value})

    def step(self, target: NavTarget) -> None:
        st = self._lean
        if target.kind != self._kind:
            self.speed_height.reset()
            self._kind = target.kind
            self._nav_count = 0
        if target.kind == "manual":
            cmd = (0.0, 0.0, 0.0, target.throttle)
        elif target.kind == "attitude":
            cmd = self.att.update_surfaces(target.roll_rad, target.pitch_rad, target.throttle, st)
        else:
            if self._nav_count % NAV_DECIMATION == 0:
                v = st.velocity_enu_mps
                pitch, thr = self.speed_height.update(target.alt_m, target.airspeed_mps,
                                                      float(st.position_enu_m[2]), float(v[2]), st.airspeed_mps)
                roll = 0.0
                if target.kind == "loiter":
                    roll = control.loiter_guidance(st.position_enu_m, v, target.center_enu_m, target.radius_m,
                                                   LOITER_DIRECTION)
                elif target.kind == "waypoint":
                    roll = l1_roll_target(st.position_enu_m, v, target.track_from_enu_m, target.center_enu_m)
                self._nav_out = (roll, pitch, thr)
            self._nav_count += 1
            cmd = self.att.update_surfaces(*self._nav_out, st)
        aileron, elevator, rudder, throttle = cmd
        if not target.armed:
            throttle = 0.0
        # the controller's outputs are finite and clipped to their ranges: set the nodes directly
        a, e, r, t = self._setters
        a(aileron)
        e(elevator)
        r(rudder)
        t(throttle)
        self._step_once()
        self._lean = self._read()

    def sim_state(self) -> SimState:
        """The full JSBSim state record (slower; for tests and logs)."""
        return self.sim.state()

    def state(self) -> VehicleState:
        return self._lean


def raw_step_rate(n_steps: int = 20000, rate_hz: float = 120.0) -> float:
    """Raw JSBSim steps per second of this model (no state records, no loops): the ceiling."""
    import time

    sim = JsbsimSim(rate_hz=rate_hz)
    sim.reset(InitialCondition())
    sim.set_controls(throttle=sim.trim.throttle)
    t0 = time.perf_counter()
    sim.step_raw(n_steps)
    return n_steps / (time.perf_counter() - t0)


__all__ = ["GAIN_PARAMS", "JsbsimFlight", "raw_step_rate"]
