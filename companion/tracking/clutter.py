"""Ground-clutter Doppler band: which detections a stationary ground reflector could have made
(issue 14, label-free sensing over ground clutter).

A monostatic sensor at ``u`` (ENU m) moving at ``v`` (m/s), at height ``h = u_z - ground_alt_m``
above flat ground, sees a stationary ground point ``g`` at range ``r = |g - u| >= h`` with the
range rate ``rdot = d|g - u|/dt = -l . v``, ``l = (g - u) / r`` the unit line of sight. Every such
``l`` has ``l_z = -h / r`` and a free azimuth ``a``:
``l = (rho cos a, rho sin a, -h / r)``, ``rho = sqrt(1 - (h / r)^2)``, so

    rdot(a) = (h / r) v_z - rho (v_x cos a + v_y sin a),
    rdot in [ (h / r) v_z - rho |v_h|,  (h / r) v_z + rho |v_h| ],   |v_h| = sqrt(v_x^2 + v_y^2).

A detection is **in the ground band** when ``r >= h - g s_r`` and its rate is inside that interval
widened by ``g s_v`` (``s_r``, ``s_v``: its standard deviations, ``g`` =
:data:`GROUND_BAND_SIGMA`). Range and rate alone cannot tell a slow or stationary obstacle in the
band from the ground (the MTI blind zone of a radar without angle measurement); what separates them
is the cross-sensor association (one object fits every sensor's range and rate, independent ground
patches do not). The label-free association uses the band to order its work, not to reject: a
detection in the band does not seed a new object (it may still join one seeded outside it, and it
may update a track), so an obstacle whose echo lies in the ground band of every sensor is not
initiated (stated limit; measured: s1 and s2 of the default JSBSim mission close at 28-32 m/s, out
of the band of the 25 m/s formation at every range).
"""

from __future__ import annotations

import numpy as np

#: Band margin in standard deviations of the detection's range and rate.
GROUND_BAND_SIGMA: float = 4.0


def ground_rate_band(position_enu_m, velocity_enu_mps, range_m, ground_alt_m: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` ``[K]`` m/s: the range rates of stationary ground points at ``range_m`` ``[K]`` m
    from sensors at ``position_enu_m`` ``[K, 3]`` moving at ``velocity_enu_mps`` ``[K, 3]``
    (module doc); NaN where the range is shorter than the height (no ground there)."""
    u = np.asarray(position_enu_m, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(velocity_enu_mps, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(range_m, dtype=np.float64).reshape(-1)
    h = u[:, 2] - float(ground_alt_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = h / r
        rho = np.sqrt(np.where((r > 0) & (np.abs(q) <= 1.0), 1.0 - q * q, np.nan))
    c = q * v[:, 2]
    vh = np.hypot(v[:, 0], v[:, 1])
    return c - rho * vh, c + rho * vh


def in_ground_band(scan, ground_alt_m: float = 0.0, sigma: float = GROUND_BAND_SIGMA) -> np.ndarray:
    """``[K] bool``: the detections of ``scan`` (:class:`companion.tracking.records.Scan`) in the
    ground band of their sensor (module doc)."""
    k = len(scan)
    if k == 0:
        return np.zeros(0, bool)
    s = scan.sensor
    u, v = scan.position_enu_m[s], scan.velocity_enu_mps[s]
    s_r, s_v = np.sqrt(scan.range_var_m2), np.sqrt(scan.range_rate_var_m2ps2)
    h = u[:, 2] - float(ground_alt_m)
    r = np.maximum(scan.range_m, h)                    # within g s_r of the height: the nadir band
    lo, hi = ground_rate_band(u, v, r, ground_alt_m)
    ok = scan.range_m >= h - sigma * s_r
    return ok & (scan.range_rate_mps >= lo - sigma * s_v) & (scan.range_rate_mps <= hi + sigma * s_v)
