"""Friend-echo rejection (issue 14, item 3): every formation member is a strong reflector in
every other member's range-Doppler map; the MUAV predicts where and gates those detections out.

Prediction (monostatic, the absolute model of :mod:`companion.fusion.absolute`): sensor ``p``
sees friend ``q`` at

    r_pq = |u_q - u_p|,   rdot_pq = (u_q - u_p)^T (udot_q - udot_p) / r_pq

(ENU m, m/s), from the *shared, estimated* navigation states; the range is folded into the
unambiguous interval (``r mod max_range_m``, the scene model's folding).

Gate (elliptical, 2 dof): detection ``k`` of sensor ``p`` is friend ``q``'s echo when

    (r_k - r_pq)^2 / S_r + (rdot_k - rdot_pq)^2 / S_v <= g^2,
    S_r = var_r,k + 2 sigma_p^2,
    S_v = var_rdot,k + 2 sigma_v^2 + 2 sigma_p^2 |w_pq,perp|^2 / r_pq^2

with ``sigma_p`` / ``sigma_v`` the per-axis navigation error of each UAV (both ends count, hence
the 2), ``w_pq,perp`` the relative velocity normal to the line of sight (a position error turns
the line of sight), and ``g^2 = FRIEND_GATE_CHI2`` (chi-square, 2 dof, P(miss a friend) = 1e-4).
A detection that is also a rate-alias candidate is tested at its alternative rate too.

Unresolved friends: friends at nearly the same range and (formation-relative) rate share a
resolution cell (4.88 m x 5.0 m/s for Table 1), so the detector reports a merged peak off by up to
a cell, and its cancellation leaves weak residual peaks (measured: -12 to 0 dB, up to 6 m off, rate
within 0.1 m/s). A detection within ``unresolved_range_m`` of a predicted friend range whose rate
passes the rate part of the gate alone (``(rdot_k - rdot_pq)^2 / S_v <= FRIEND_RATE_CHI2``) is
also a friend echo. Deviation, stated: an obstacle co-moving with the formation (same range
rate within the gate) and within that range of a friend is masked (the map cannot separate them).
Cost: ``O(K P)`` per scan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.tracking.records import Scan

#: chi-square 2-dof quantile at 1 - 1e-4: a true friend echo escapes the gate once in 1e4.
FRIEND_GATE_CHI2: float = 18.42
#: chi-square 1-dof quantile at 1 - 1e-4 (rate-only test of unresolved friends).
FRIEND_RATE_CHI2: float = 15.14
#: Range window of the unresolved-friend test: 1.5 range resolution cells of Table 1 (4.88 m), m.
UNRESOLVED_RANGE_M: float = 7.3


@dataclass(frozen=True)
class FriendGate:
    """Gate settings: ``chi2`` (2 dof), per-axis navigation error of each UAV ``nav_pos_sigma_m``
    (m) and ``nav_vel_sigma_mps`` (m/s; 0 = exact navigation)."""

    chi2: float = FRIEND_GATE_CHI2
    nav_pos_sigma_m: float = 0.5
    nav_vel_sigma_mps: float = 0.2
    unresolved_range_m: float = UNRESOLVED_RANGE_M
    rate_chi2: float = FRIEND_RATE_CHI2

    def __post_init__(self) -> None:
        for name in ("chi2", "nav_pos_sigma_m", "nav_vel_sigma_mps", "unresolved_range_m", "rate_chi2"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


def predict_friend_measurements(position_enu_m, velocity_enu_mps, max_range_m: float = np.inf
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(range [P, P] m, range rate [P, P] m/s, |w_perp|^2 / r^2 [P, P] 1/s^2)`` of friend ``q``
    (column) in sensor ``p``'s map (row), range folded modulo ``max_range_m``; diagonal NaN."""
    u = np.asarray(position_enu_m, dtype=np.float64)
    w = np.asarray(velocity_enu_mps, dtype=np.float64)
    d = u[None, :, :] - u[:, None, :]
    dv = w[None, :, :] - w[:, None, :]
    r = np.linalg.norm(d, axis=-1)
    eye = np.eye(u.shape[0], dtype=bool)
    r_safe = np.where(eye | (r <= 0), np.nan, r)
    rd = np.einsum("pqk,pqk->pq", d, dv) / r_safe
    perp2 = np.maximum(np.einsum("pqk,pqk->pq", dv, dv) - rd**2, 0.0) / r_safe**2
    rf = np.mod(r_safe, max_range_m) if np.isfinite(max_range_m) else r_safe
    return rf, rd, perp2


def friend_mask(scan: Scan, gate: FriendGate = FriendGate(), max_range_m: float = np.inf,
                alt_range_rate_mps=None) -> tuple[np.ndarray, np.ndarray]:
    """``(is_friend [K] bool, friend_row [K] int, -1 where none)``: which detections of ``scan`` are
    predicted friend echoes (module doc). ``alt_range_rate_mps`` ``[K]`` (NaN where none): the
    alternative rate of rate-alias candidates, also tested."""
    k = len(scan)
    if k == 0 or scan.n_sensors < 2:
        return np.zeros(k, bool), np.full(k, -1, np.int64)
    r, rd, perp2 = predict_friend_measurements(scan.position_enu_m, scan.velocity_enu_mps, max_range_m)
    rp, rdp, pp = r[scan.sensor], rd[scan.sensor], perp2[scan.sensor]              # [K, P]
    sp2, sv2 = gate.nav_pos_sigma_m**2, gate.nav_vel_sigma_mps**2
    s_r = scan.range_var_m2[:, None] + 2.0 * sp2
    s_v = scan.range_rate_var_m2ps2[:, None] + 2.0 * sv2 + 2.0 * sp2 * pp
    dr2 = (scan.range_m[:, None] - rp) ** 2 / s_r
    dv2 = (scan.range_rate_mps[:, None] - rdp) ** 2 / s_v
    if alt_range_rate_mps is not None:
        alt = np.asarray(alt_range_rate_mps, dtype=np.float64)[:, None]
        dv2 = np.fmin(dv2, np.where(np.isfinite(alt), (alt - rdp) ** 2 / s_v, np.inf))
    d2 = dr2 + dv2
    d2 = np.where(np.isfinite(d2), d2, np.inf)
    inside = (d2 <= gate.chi2) | ((np.abs(scan.range_m[:, None] - rp) <= gate.unresolved_range_m)
                                  & (dv2 <= gate.rate_chi2))
    best = np.argmin(np.where(inside, d2, np.inf), axis=1)
    hit = inside.any(axis=1)
    return hit, np.where(hit, best, -1)
