"""Iterative ML fallback of the difference model (Levenberg-Marquardt on eq. 49), for ``P = 4``
with a prior (TWLS needs ``P >= 5``)."""

from __future__ import annotations

import numpy as np

from companion.fusion import formation_crlb as fc
from companion.fusion.obstacle import POS, VEL
from companion.fusion.twls_common import MIN_SENSORS_ML, validate_arrays


# ----------------------------------------------------------------------------------------
# iterative ML fallback (Gauss-Newton / Levenberg-Marquardt)
# ----------------------------------------------------------------------------------------
def ml_fix(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var, initial_state,
           *, max_iter: int = 50, tol: float = 1e-10, validate: bool = True):
    """ML estimate of ``[s; s_dot]`` by Levenberg-Marquardt on eq. (49), started at ``initial_state``.

    Unbatched: ``sensor_pos`` ``[P, 3]``, ..., ``initial_state`` ``[6]`` (the predicted
    obstacle state). Works down to ``P = 4`` (6 equations, 6 unknowns). Returns
    ``(state [6], iterations, converged, final_cost)``; cost is the whitened squared residual.
    """
    if validate:
        arrs, _ = validate_arrays(sensor_pos, sensor_vel, range_diff, rate_diff, range_var, rate_var,
                                  min_sensors=MIN_SENSORS_ML)
        U, Ud = arrs["sensor_pos"][0], arrs["sensor_vel"][0]
        meas = np.concatenate([arrs["range_diff"][0], arrs["rate_diff"][0]])
        rv, vv = arrs["range_var"][0], arrs["rate_var"][0]
    else:
        U, Ud = np.asarray(sensor_pos, float), np.asarray(sensor_vel, float)
        meas = np.concatenate([range_diff, rate_diff])
        rv, vv = np.asarray(range_var, float), np.asarray(rate_var, float)
    x = np.asarray(initial_state, dtype=np.float64)
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"initial_state must be a finite (6,) obstacle state, got shape {x.shape}")
    L = np.linalg.cholesky(fc.q_matrix(rv, vv))

    def resid(z):
        res = meas - fc.measurement_model(z[POS], z[VEL], U, Ud)
        return np.linalg.solve(L, res)

    e = resid(x)
    cost = float(e @ e)
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        J = np.linalg.solve(L, fc.jacobian(x[POS], x[VEL], U, Ud))
        JtJ = J.T @ J
        g = J.T @ e
        improved = False
        for _ in range(20):
            A = JtJ + lam * np.diag(np.diag(JtJ) + 1e-12)
            try:
                step = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            xn = x + step
            en = resid(xn)
            cn = float(en @ en)
            if np.isfinite(cn) and cn <= cost:
                x, e, cost = xn, en, cn
                lam = max(lam / 10.0, 1e-12)
                improved = True
                break
            lam *= 10.0
        if not improved or np.linalg.norm(step) <= tol * (1.0 + np.linalg.norm(x)):
            converged = improved or cost < 1e-20
            break
    return x, it, converged, cost

