"""The paper's 13-vector state of UAV i (Section IV-A), normalised (pure numpy, no torch/gymnasium).

``s_i = (x_i, y_i, z_i, chi_i, gamma_i, xdot_i, ydot_i, zdot_i, x_ie, y_ie, z_ie, e_d, e_v)``

Normalisation (each component divided by its scale; documented so a companion can
build the same vector):

====================  ==============  ===========================================
component             scale           note
====================  ==============  ===========================================
position, VFT (ENU)   POS_SCALE_M     1000 m; ENU about the mission origin
chi (track, eq. 1-2)  pi rad          atan2(ydot, xdot); 0 when the speed is < 1e-6 m/s
gamma (flight path)   pi/2 rad        atan2(zdot, horizontal speed) (= arcsin(zdot/V))
velocity (ENU)        VEL_SCALE_MPS   78 m/s, the paper's speed limit
e_d (eq. 13)          ED_SCALE_M      100 m
e_v (eq. 14)          VEL_SCALE_MPS   velocity error against the virtual LEADER
====================  ==============  ===========================================
"""

from __future__ import annotations

import numpy as np

POS_SCALE_M: float = 1000.0
VEL_SCALE_MPS: float = 78.0
ED_SCALE_M: float = 100.0

OBS_DIM: int = 13
#: Named slots of the 13-vector.
OBS_POS = slice(0, 3)
OBS_CHI = 3
OBS_GAMMA = 4
OBS_VEL = slice(5, 8)
OBS_VFT = slice(8, 11)
OBS_ED = 11
OBS_EV = 12


def track_and_flight_path(vel_enu_mps) -> tuple[float, float]:
    """Track angle chi (from east, CCW) and flight-path angle gamma, rad, of an ENU velocity ``[3]``."""
    v = np.asarray(vel_enu_mps, dtype=np.float64).reshape(3)
    vh = float(np.hypot(v[0], v[1]))
    if vh < 1e-6 and abs(v[2]) < 1e-6:
        return 0.0, 0.0
    return float(np.arctan2(v[1], v[0])), float(np.arctan2(v[2], vh))


def observation(pos_enu_m, vel_enu_mps, vft_enu_m, leader_vel_enu_mps) -> np.ndarray:
    """Normalised 13-vector ``[13] float32`` from UAV position/velocity, its VFT and the leader's velocity (ENU)."""
    p = np.asarray(pos_enu_m, dtype=np.float64).reshape(3)
    v = np.asarray(vel_enu_mps, dtype=np.float64).reshape(3)
    q = np.asarray(vft_enu_m, dtype=np.float64).reshape(3)
    lv = np.asarray(leader_vel_enu_mps, dtype=np.float64).reshape(3)
    for name, a in (("pos_enu_m", p), ("vel_enu_mps", v), ("vft_enu_m", q), ("leader_vel_enu_mps", lv)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"observation: {name} must be finite, got {a}")
    chi, gam = track_and_flight_path(v)
    out = np.empty(OBS_DIM, dtype=np.float64)
    out[OBS_POS] = p / POS_SCALE_M
    out[OBS_CHI] = chi / np.pi
    out[OBS_GAMMA] = gam / (np.pi / 2)
    out[OBS_VEL] = v / VEL_SCALE_MPS
    out[OBS_VFT] = q / POS_SCALE_M
    out[OBS_ED] = np.linalg.norm(q - p) / ED_SCALE_M
    out[OBS_EV] = np.linalg.norm(lv - v) / VEL_SCALE_MPS
    return out.astype(np.float32)


#: Observation bound (normalised units): the training environments clip every observation to +-this.
OBS_BOUND: float = 100.0


def training_observation(pos_enu_m, vel_enu_mps, vft_now_enu_m, vft_ahead_enu_m, leader_vel_enu_mps) -> np.ndarray:
    """The policy input exactly as the training environments build it, ``[P, 13] float32``.

    ``pos, vel, vft_now, vft_ahead``: ``[P, 3]`` (or ``[3]`` for one UAV) ENU m / m/s; ``leader_vel``:
    ``[3]`` or ``[P, 3]`` ENU m/s. The VFT slot is ``vft_ahead`` (``u_ie(t + L)`` with the policy's
    look-ahead ``L``, :attr:`companion.awpf.policy.Policy.lookahead_s`), the ``e_d`` slot is eq. (13) at
    the current time, ``|vft_now - pos| / ED_SCALE_M``, and the result is clipped to ``+-OBS_BOUND``
    (``AwpfEnv._obs``). With ``L = 0`` pass the same array twice.
    """
    p = np.atleast_2d(np.asarray(pos_enu_m, dtype=np.float64))
    v = np.atleast_2d(np.asarray(vel_enu_mps, dtype=np.float64))
    qn = np.atleast_2d(np.asarray(vft_now_enu_m, dtype=np.float64))
    qa = np.atleast_2d(np.asarray(vft_ahead_enu_m, dtype=np.float64))
    lv = np.atleast_2d(np.asarray(leader_vel_enu_mps, dtype=np.float64))
    n = p.shape[0]
    if lv.shape[0] == 1:
        lv = np.repeat(lv, n, axis=0)
    for name, a in (("vel_enu_mps", v), ("vft_now_enu_m", qn), ("vft_ahead_enu_m", qa), ("leader_vel_enu_mps", lv)):
        if a.shape != (n, 3) or p.shape[1] != 3:
            raise ValueError(f"training_observation: {name} has shape {a.shape}, expected ({n}, 3) like pos_enu_m")
    obs = np.stack([observation(p[i], v[i], qa[i], lv[i]) for i in range(n)])
    obs[:, OBS_ED] = np.linalg.norm(qn - p, axis=1) / ED_SCALE_M
    return np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32)
