"""SIM_STATE (MAVLink common #108) of the SITL autopilot: the simulator's TRUE state, as ArduPilot's
SITL sends it (issue 15). Streamed only when asked (``SR_SIM_STATE``, default 0 Hz): the launcher
asks for it when the scenario has navigation errors, so that the companion can hand the world's
referee and echo synthesis the truth (``uav/<id>/truth``) while it flies on the estimate."""

from __future__ import annotations

import math

from companion import frames


def sim_state_message(mav, st, lat_deg: float, lon_deg: float, alt_m: float):
    """SIM_STATE of the true :class:`sitl.mavlink_surface.VehicleState` ``st`` at (lat, lon, alt):
    attitude (quaternion and Euler), body rates, position (float degrees and the degE7 extension
    fields), NED velocity m/s; accelerations are not in the record (0)."""
    q = frames.euler_to_quaternion(st.roll_rad, st.pitch_rad, st.yaw_rad)
    v = st.velocity_enu_mps
    yaw = (st.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    return mav.sim_state_encode(q[0], q[1], q[2], q[3], st.roll_rad, st.pitch_rad, yaw, 0.0, 0.0, 0.0,
                                st.rollspeed_rps, st.pitchspeed_rps, st.yawspeed_rps, lat_deg, lon_deg, alt_m,
                                0.0, 0.0, float(v[1]), float(v[0]), float(-v[2]),
                                int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)))
