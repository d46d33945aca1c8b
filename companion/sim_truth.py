"""SITL only (issue 15): the true position of a UAV from its autopilot's SIM_STATE (MAVLink #108),
converted to the mission ENU frame exactly as GLOBAL_POSITION_INT is (``companion.geodetic``), so
that with zero navigation error truth and estimate agree. The companion publishes it on
``uav/<id>/truth`` for the world's referee and echoes; it never enters the companion's guidance."""

from __future__ import annotations

import numpy as np

from companion.geodetic import GeodeticOrigin, enu_state_from_global_position_int


def sim_state_fix(msg, origin: GeodeticOrigin) -> tuple[np.ndarray, np.ndarray]:
    """``(position ENU m [3], velocity ENU m/s [3])`` of a SIM_STATE message about ``origin``."""
    lat = int(msg.lat_int) if getattr(msg, "lat_int", 0) else int(round(float(msg.lat) * 1e7))
    lon = int(msg.lon_int) if getattr(msg, "lon_int", 0) else int(round(float(msg.lon) * 1e7))
    s = enu_state_from_global_position_int(lat, lon, int(round(float(msg.alt) * 1000)), 0,
                                           int(round(float(msg.vn) * 100)), int(round(float(msg.ve) * 100)),
                                           int(round(float(msg.vd) * 100)), origin)
    return np.asarray(s.pos_enu_m, dtype=np.float64), np.asarray(s.vel_enu_mps, dtype=np.float64)
