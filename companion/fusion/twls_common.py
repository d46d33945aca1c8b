"""Constants and input validation shared by the TWLS modules (:mod:`companion.fusion.twls`,
:mod:`~companion.fusion.twls_lean`, :mod:`~companion.fusion.ml`, :mod:`~companion.fusion.fuse`)."""

from __future__ import annotations

import numpy as np

#: Minimum sensors for TWLS stage 1 (8 unknowns from 2P-2 rows).
MIN_SENSORS_TWLS = 5
#: Minimum sensors for the ML fix (6 unknowns from 2P-2 rows).
MIN_SENSORS_ML = 4
#: Sensors closer than this (m) are duplicates.
DUPLICATE_TOL_M = 1e-6
#: Out-of-plane singular value / in-plane largest below which the planar mode is used.
PLANAR_TOL = 2e-2
#: Gauss-Newton steps (eq. 49) applied automatically after the planar mode when the sensors
#: are only nearly coplanar (the out-of-plane known terms come from the prior; the
#: fixed-point iteration on them alone is not stable for every geometry).
NEAR_PLANAR_GN_STEPS = 2
#: Out-of-plane offset / velocity below which a formation counts as exactly coplanar (round-off).
COPLANAR_TOL_M = 1e-9
COPLANAR_TOL_MPS = 1e-9
#: Stage-1 (scaled) condition number above which Gauss-Newton steps follow TWLS automatically.
REFINE_CONDITION = 1e8
#: Gauss-Newton steps after an ill-conditioned stage 1 (and from the prior after an inconsistent fix).
ILL_CONDITIONED_GN_STEPS = 6
#: Gauss-Newton steps on eq. (49) after every TWLS fix in fuse_reports (the ML polish: TWLS alone is
#: efficient only at small noise; at 0 dB its full-mode fixes had a mean NEES of 5.2 against 3).
ML_POLISH_STEPS = 20
#: The ML polish stops once a step moves the fix by less than this many of its own standard deviations.
ML_POLISH_SIGMA_TOL = 1e-3
#: ML cost (eq. 49, chi-square with 2P-8 dof for TWLS) above which a fix counts as inconsistent.
INCONSISTENT_COST = 1e3
#: Gauss-Newton trust region: largest position step as a fraction of the range to the MUAV.
GN_MAX_STEP_FRACTION = 0.1
#: Between PLANAR_TOL and this flatness both modes run and the lower ML cost wins.
DUAL_TOL = 0.3
#: Elevation of the obstacle over the sensor plane (rad) below which a planar fix is 'degenerate'.
MIN_ELEVATION_RAD = np.deg2rad(2.0)
#: A fix farther than this from the MUAV (m) is treated as a failed solve.
MAX_RANGE_M = 1e6
#: Normalised FIM condition number above which a fix is 'degenerate'.
MAX_FIM_CONDITION = 1e10


# ----------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------
def validate_arrays(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var,
                    min_sensors: int = 2):
    """Check shapes/finiteness/duplicates; returns float64 arrays with a batch axis.

    ``sensor_pos``/``sensor_vel`` ``[N, P, 3]`` or ``[P, 3]``; ``range_diff``/``rate_diff``
    ``[N, P-1]`` or ``[P-1]``; variances ``[N, P]`` or ``[P]`` (> 0). Raises ValueError
    naming the problem.
    """
    U = np.asarray(sensor_pos, dtype=np.float64)
    single = U.ndim == 2
    arrs = {"sensor_pos": U, "sensor_vel": np.asarray(sensor_vel, dtype=np.float64),
            "range_diff": np.asarray(range_diff, dtype=np.float64),
            "rate_diff": np.asarray(rate_diff, dtype=np.float64),
            "range_var": np.asarray(range_var, dtype=np.float64),
            "rate_var": np.asarray(rate_var, dtype=np.float64)}
    if single:
        arrs = {k: v[None] for k, v in arrs.items()}
    U = arrs["sensor_pos"]
    if U.ndim != 3 or U.shape[-1] != 3:
        raise ValueError(f"sensor_pos must have shape (P, 3) or (N, P, 3), got {np.shape(sensor_pos)}")
    n, p = U.shape[:2]
    want = {"sensor_vel": (n, p, 3), "range_diff": (n, p - 1), "rate_diff": (n, p - 1),
            "range_var": (n, p), "rate_var": (n, p)}
    for k, shp in want.items():
        if arrs[k].shape != shp:
            got = arrs[k].shape[1:] if single else arrs[k].shape
            exp = shp[1:] if single else shp
            raise ValueError(f"{k} must have shape {exp}, got {got}")
    for k, v in arrs.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{k} contains NaN or inf")
    for k in ("range_var", "rate_var"):
        if np.any(arrs[k] <= 0.0):
            raise ValueError(f"{k} must be > 0")
    if p < min_sensors:
        raise ValueError(f"need at least {min_sensors} UAVs for this method, got {p}")
    diff = U[:, :, None, :] - U[:, None, :, :]
    dist = np.sqrt(np.einsum("npqk,npqk->npq", diff, diff))
    dist[:, np.arange(p), np.arange(p)] = np.inf
    if np.any(dist < DUPLICATE_TOL_M):
        raise ValueError("duplicate UAV positions: two sensors closer than "
                         f"{DUPLICATE_TOL_M} m make the differences degenerate")
    return arrs, single

