"""Envelope-aware avoidance: where a fixed wing can actually be over the coming seconds.

The paper's trigger (Section IV-E, ``r_i < r_s``) and Skyweave's first predictive trigger (the
closest approach of the straight relative motion on the *commanded* velocity) both assume the
vehicle flies its command at once. A fixed wing does not: it rolls at a finite rate to a bank
limited by ``max_bank_rad`` and the load factor, then turns with a bounded lateral acceleration,
while its speed stays in the airspeed band. Measured in the head-on fixed-wing encounter of
``tests/integration/test_runner_fixedwing.py`` (8 seeds, point-mass eq. 1-9 with bank and load
limits): the straight-line trigger collides in 3 of 8 seeds, because a command that "clears" the
sphere on paper is still being turned into when the obstacle arrives, and the trigger then
releases and re-arms on alternate sides.

This module predicts the vehicle's path under a stated response model and the obstacle's path
under its estimated velocity (all ENU, m, m/s, s):

* velocity response: first order toward the command with time constant ``response_s``, the
  acceleration magnitude limited to ``max_accel_mps2`` (the lateral limit ``g tan(max_bank)``,
  itself capped by ``g sqrt(n_max^2 - 1)``; see :func:`lateral_accel_limit`), after a dead time
  ``delay_s`` (one guidance cycle plus the command latency);
* the closest approach of that path to the obstacle over ``horizon_s``.

Pure numpy, vectorised over UAVs (``[P, 3]``). Used by :func:`companion.guidance.nhsf.nhsf_step`
when ``[avoidance] reach = "envelope"``; ``reach = "instant"`` keeps the straight-line prediction.
"""

from __future__ import annotations

import math

import numpy as np

from companion.constants import GRAVITY_MPS2

#: Integration step of the path prediction (s): 0.25 s keeps the closest approach within a few cm
#: at the 35-60 m/s closing speeds of the shipped scenarios (the error is at most v_rel dt^2 a / 8).
PREDICT_STEP_S = 0.25


def lateral_accel_limit(max_bank_rad: float, max_load_factor: float) -> float:
    """Largest sustained lateral acceleration of a coordinated level turn (m/s^2).

    ``a = g tan(phi_max)``, capped by the load factor: ``n = 1/cos(phi)`` so ``a <= g sqrt(n_max^2 - 1)``.
    """
    if not (0.0 < max_bank_rad < math.pi / 2):
        raise ValueError(f"max_bank_rad must be in (0, pi/2), got {max_bank_rad}")
    if not (math.isfinite(max_load_factor) and max_load_factor >= 1.0):
        raise ValueError(f"max_load_factor must be finite and >= 1, got {max_load_factor}")
    return GRAVITY_MPS2 * min(math.tan(max_bank_rad), math.sqrt(max_load_factor**2 - 1.0))


def predict_path(pos_enu_m, vel_enu_mps, v_cmd_enu_mps, *, horizon_s: float, response_s: float,
                 max_accel_mps2: float, delay_s: float = 0.0, step_s: float = PREDICT_STEP_S,
                 climb_limits_mps: tuple[float, float] | None = None) -> np.ndarray:
    """Predicted positions ``[P, N+1, 3]`` (m, ENU) at ``t = 0, step, ..., N step`` (``N step >= horizon_s``).

    The velocity holds for ``delay_s``, then follows ``dv/dt = clip((v_cmd - v) / response_s)``
    with ``|dv/dt| <= max_accel_mps2`` (semi-implicit Euler, step ``step_s``). ``v_cmd`` is held
    constant over the horizon; ``climb_limits_mps = (max_sink, max_climb)`` (both >= 0) clips its
    up component first (a fixed wing's vertical speed is bounded by its climb and sink rates, far
    below its lateral agility). Raises ``ValueError`` on bad shapes or parameters.
    """
    p = np.asarray(pos_enu_m, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(vel_enu_mps, dtype=np.float64).reshape(-1, 3).copy()
    c = np.asarray(v_cmd_enu_mps, dtype=np.float64).reshape(-1, 3)
    if not (p.shape == v.shape == c.shape):
        raise ValueError(f"shapes differ: pos {p.shape}, vel {v.shape}, v_cmd {c.shape}")
    for name, x in (("horizon_s", horizon_s), ("response_s", response_s), ("max_accel_mps2", max_accel_mps2),
                    ("step_s", step_s)):
        if not (math.isfinite(x) and x > 0):
            raise ValueError(f"{name} must be finite and > 0, got {x}")
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise ValueError(f"delay_s must be finite and >= 0, got {delay_s}")
    if climb_limits_mps is not None:
        sink, climb = climb_limits_mps
        if not (sink >= 0 and climb >= 0):
            raise ValueError(f"climb_limits_mps must be two numbers >= 0, got {climb_limits_mps}")
        c = c.copy()
        c[:, 2] = np.clip(c[:, 2], -sink, climb)
    n = int(math.ceil(horizon_s / step_s - 1e-9))
    out = np.empty((p.shape[0], n + 1, 3))
    out[:, 0] = p
    pos = p.copy()
    for k in range(1, n + 1):
        if (k - 1) * step_s >= delay_s - 1e-12:
            a = (c - v) / response_s
            amag = np.linalg.norm(a, axis=1)
            scale = np.where(amag > max_accel_mps2, max_accel_mps2 / np.maximum(amag, 1e-12), 1.0)
            v = v + a * (scale * step_s)[:, None]
        pos = pos + v * step_s
        out[:, k] = pos
    return out


def path_closest_approach(path_enu_m, obstacle_pos_enu_m, obstacle_vel_enu_mps,
                          step_s: float = PREDICT_STEP_S) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of predicted paths ``[P, N+1, 3]`` to an obstacle on a straight line.

    The obstacle is at ``s + s_dot t`` (``[3]`` each); between samples the relative motion is taken
    as straight, so the minimum is exact per segment. Returns ``(distance [P] m, time [P] s)``.
    """
    path = np.asarray(path_enu_m, dtype=np.float64)
    s = np.asarray(obstacle_pos_enu_m, dtype=np.float64).reshape(3)
    sd = np.asarray(obstacle_vel_enu_mps, dtype=np.float64).reshape(3)
    t = np.arange(path.shape[1]) * step_s
    rel = path - (s[None, None, :] + t[None, :, None] * sd[None, None, :])
    a, b = rel[:, :-1], rel[:, 1:]
    w = b - a
    ww = np.einsum("pni,pni->pn", w, w)
    f = np.clip(np.where(ww > 1e-12, -np.einsum("pni,pni->pn", a, w) / np.maximum(ww, 1e-12), 0.0), 0.0, 1.0)
    d = np.linalg.norm(a + w * f[..., None], axis=2)
    k = np.argmin(d, axis=1)
    rows = np.arange(path.shape[0])
    return d[rows, k], (k + f[rows, k]) * step_s


def keep_speed(v_new_enu_mps, min_speed_mps: float) -> np.ndarray:
    """Stretch rows of ``v_new`` (``[P, 3]`` m/s) along their own direction to at least ``min_speed_mps``.

    A fixed wing cannot slow below its airspeed band, so an avoidance command that the cone-edge
    projection shortened is flown at the band's edge instead (the direction is what avoids).
    Rows of zero length are returned unchanged.
    """
    v = np.asarray(v_new_enu_mps, dtype=np.float64).reshape(-1, 3)
    if not (math.isfinite(min_speed_mps) and min_speed_mps >= 0):
        raise ValueError(f"min_speed_mps must be finite and >= 0, got {min_speed_mps}")
    n = np.linalg.norm(v, axis=1)
    scale = np.where(n > 1e-9, np.maximum(n, min_speed_mps) / np.maximum(n, 1e-12), 1.0)
    return v * scale[:, None]
