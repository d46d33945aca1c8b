"""One-cycle measurement model of either fusion model with its whitening bound once (latency path).

Both models share the absolute terms of UAV ``i`` (ENU): ``d_i = s - u_i`` (m),
``w_i = s_dot - u_dot_i`` (m/s), ``r_i = |d_i|``, ``rdot_i = d_i^T w_i / r_i`` and the Jacobian rows
``a_i = d_i / r_i``, ``b_i = (w_i - rdot_i a_i) / r_i`` of eq. (52)-(53). The absolute model measures
``h = [r; rdot]`` (``[2P]``), the paper's difference model ``T h`` (eq. 40-41, ``T`` of
:func:`companion.fusion.absolute.difference_matrix`, ``[2P-2]``). With ``W = L^-1`` of the
measurement covariance ``L L^T`` the whitened residual is ``e(x) = W (z - T h(x))`` and the whitened
Jacobian ``(W T) dh/dx``, so one product per evaluation serves both models. (The residual is not
formed as ``W z - (W T) h``: for the absolute model that cancels ``|W z| ~ 1e5`` down to ``|e| ~ 1``
and the lost digits stall Gauss-Newton's line search at ~1e-6 sigma.)

:class:`LeanModel` precomputes ``T`` and ``W T`` for one fusion cycle; its methods are what
:func:`companion.fusion.gauss_newton.gauss_newton`, the CRLB and the mirror check evaluate. Same
mathematics as :func:`companion.fusion.formation_crlb.measurement_model` / ``jacobian`` and
:func:`companion.fusion.absolute.absolute_model` / ``absolute_jacobian`` (equal to round-off), with
a fraction of their numpy calls. Unbatched; inputs not validated.
"""

from __future__ import annotations

import numpy as np


def abs_measurements(state, sensor_pos, sensor_vel) -> np.ndarray:
    """``h = [r_1..r_P, rdot_1..rdot_P]`` (m, m/s), ``[2P]``, of the state ``[6]``."""
    d = state[:3] - sensor_pos
    r = np.sqrt((d * d).sum(1))
    return np.concatenate([r, (d * (state[3:] - sensor_vel)).sum(1) / r])


def abs_jacobian(state, sensor_pos, sensor_vel) -> np.ndarray:
    """``dh/dx`` = ``[[A, 0], [B, A]]`` (rows ``a_i``, ``b_i`` of eq. 52-53), ``[2P, 6]``."""
    d = state[:3] - sensor_pos
    w = state[3:] - sensor_vel
    r = np.sqrt((d * d).sum(1))[:, None]
    a = d / r
    p = a.shape[0]
    H = np.zeros((2 * p, 6))
    H[:p, :3] = a
    H[p:, :3] = (w - (w * a).sum(1)[:, None] * a) / r
    H[p:, 3:] = a
    return H


class LeanModel:
    """Whitened model of one cycle: ``model`` ``"absolute"`` or ``"difference"``.

    ``sensor_pos``/``sensor_vel`` ``[P, 3]`` (reference first), ``z`` the model's measurements
    (``[2P]`` absolute, ``[2P-2]`` differences), ``whiten`` ``W = L^-1`` (``[M, M]``) of their
    covariance. ``residual(x)`` ``[M]``, ``jacobian(x)`` ``[M, 6]``, ``cost(x)`` (chi-square),
    ``information(x)`` ``H^T H`` ``[6, 6]`` (the FIM, eq. 50 form)."""

    __slots__ = ("U", "Ud", "T", "WT", "whiten", "z")

    def __init__(self, model: str, sensor_pos, sensor_vel, z, whiten):
        self.U = sensor_pos
        self.Ud = sensor_vel
        self.z = z
        self.whiten = whiten
        if model == "difference":
            p = sensor_pos.shape[0]
            # W T without forming T: column 0 / p of T are -1 on their block, the rest the identity
            WT = np.zeros((whiten.shape[0], 2 * p))
            m = p - 1
            WT[:, 1:p] = whiten[:, :m]
            WT[:, p + 1:] = whiten[:, m:]
            WT[:, 0] = -whiten[:, :m].sum(1)
            WT[:, p] = -whiten[:, m:].sum(1)
            self.WT = WT
            T = np.zeros((2 * m, 2 * p))
            T[:m, 0] = T[m:, p] = -1.0
            T[np.arange(m), np.arange(1, p)] = 1.0
            T[m + np.arange(m), p + np.arange(1, p)] = 1.0
            self.T = T
        else:
            self.WT = whiten
            self.T = None

    def residual(self, x) -> np.ndarray:
        h = abs_measurements(x, self.U, self.Ud)
        return self.whiten @ (self.z - (h if self.T is None else self.T @ h))

    def jacobian(self, x) -> np.ndarray:
        return self.WT @ abs_jacobian(x, self.U, self.Ud)

    def cost(self, x) -> float:
        e = self.residual(x)
        return float(e @ e)

    def information(self, x) -> np.ndarray:
        H = self.jacobian(x)
        return H.T @ H
