"""The VFEO problem, eq. (58)-(59): its data, constraints (57a)-(57e), objective eq. (56) and the
exterior penalty eq. (59), shared by both solvers in :mod:`companion.fusion.vfeo` (which documents
the constraints, the deviations and the solvers; split out of it to keep each module one job).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.fusion import formation_crlb as fc
from companion.fusion import vft

#: Table 1 defaults.
ZETA_M = 0.5
RADIUS_M = 20.0
R_MIN_M = 5.0
R_S_M = 5.0
#: Section VI-A: control speed |u_dot| in [0, 78] m/s; control cycle 1 s.
V_MAX_MPS = 78.0
DT_S = 1.0
#: Constraint tolerance the fast solver guarantees (m).
CONSTRAINT_TOL_M = 1e-3


@dataclass(frozen=True)
class VfeoProblem:
    """One VFEO instance (eq. 58). Arrays ENU, m and m/s.

    ``obstacle_pos``/``obstacle_vel``: predicted obstacle at k+1 ``[3]``;
    ``leader_pos``/``leader_vel``: virtual leader at k+1 ``[3]``;
    ``current_pos``: ``u_i(k)`` ``[P, 3]``; ``range_var``/``rate_var``: ``[P]``.
    """

    obstacle_pos: np.ndarray
    obstacle_vel: np.ndarray
    leader_pos: np.ndarray
    leader_vel: np.ndarray
    current_pos: np.ndarray
    range_var: np.ndarray
    rate_var: np.ndarray
    radius_m: float = RADIUS_M
    r_min_m: float = R_MIN_M
    r_s_m: float = R_S_M
    v_max_mps: float = V_MAX_MPS
    dt_s: float = DT_S
    altitude_offsets_m: np.ndarray | None = None   #: [P] (57b) offsets from the leader's altitude, m
    fusion_model: str = "difference"               #: objective: "difference" (eq. 56) or "absolute"

    def __post_init__(self) -> None:
        for nm in ("obstacle_pos", "obstacle_vel", "leader_pos", "leader_vel"):
            a = np.asarray(getattr(self, nm), dtype=np.float64)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{nm} must be a finite (3,) vector, got shape {a.shape}")
            object.__setattr__(self, nm, a)
        u = np.asarray(self.current_pos, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != 3 or not np.all(np.isfinite(u)):
            raise ValueError(f"current_pos must be a finite (P, 3) array, got shape {u.shape}")
        p = u.shape[0]
        if p < 4:
            raise ValueError(f"VFEO needs at least 4 UAVs (the CRLB needs 2P-2 >= 6), got {p}")
        object.__setattr__(self, "current_pos", u)
        off = np.zeros(p) if self.altitude_offsets_m is None else np.asarray(self.altitude_offsets_m, dtype=np.float64)
        if off.shape != (p,) or not np.all(np.isfinite(off)):
            raise ValueError(f"altitude_offsets_m must be a finite ({p},) array, got shape {off.shape}")
        object.__setattr__(self, "altitude_offsets_m", off)
        if self.fusion_model not in ("difference", "absolute"):
            raise ValueError(f"fusion_model must be 'difference' or 'absolute', got {self.fusion_model!r}")
        for nm in ("range_var", "rate_var"):
            a = np.broadcast_to(np.asarray(getattr(self, nm), dtype=np.float64), (p,)).copy()
            if not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise ValueError(f"{nm} must be finite and > 0 with shape ({p},)")
            object.__setattr__(self, nm, a)
        for nm in ("radius_m", "v_max_mps", "dt_s"):
            v = float(getattr(self, nm))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{nm} must be finite and > 0, got {v}")
        for nm in ("r_min_m", "r_s_m"):
            v = float(getattr(self, nm))
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{nm} must be finite and >= 0, got {v}")
        if self.r_min_m >= 2.0 * self.radius_m:
            raise ValueError(f"r_min_m {self.r_min_m} >= formation diameter {2 * self.radius_m}")
        if p * self.min_gap_rad > 2.0 * np.pi + 1e-12:
            raise ValueError(f"{p} UAVs cannot keep r_min={self.r_min_m} m on a circle of radius "
                             f"{self.radius_m} m (57d infeasible)")

    @property
    def n_uavs(self) -> int:
        return self.current_pos.shape[0]

    @property
    def min_gap_rad(self) -> float:
        """Smallest angle between two UAVs on the circle that keeps (57d)."""
        return 2.0 * float(np.arcsin(min(self.r_min_m / (2.0 * self.radius_m), 1.0)))

    @property
    def step_m(self) -> float:
        """(57c) largest displacement in one step, ``v_max dT`` (m)."""
        return self.v_max_mps * self.dt_s

    def positions(self, angles_rad) -> np.ndarray:
        """Points on the circle at the leader's altitude (plus ``altitude_offsets_m``) for absolute
        angles ``[P]``: ``[P, 3]``."""
        u = vft.vft_positions(self.leader_pos, self.radius_m, angles_rad)
        return u + np.column_stack([np.zeros((self.n_uavs, 2)), self.altitude_offsets_m])

    def centres(self) -> np.ndarray:
        """(57a) circle centre of each UAV, ``[P, 3]``: the leader raised by its altitude offset."""
        c = np.tile(self.leader_pos, (self.n_uavs, 1))
        c[:, 2] += self.altitude_offsets_m
        return c

    def sensor_vel(self) -> np.ndarray:
        return np.broadcast_to(self.leader_vel, (self.n_uavs, 3))


@dataclass(frozen=True)
class VfeoResult:
    """Result of one VFEO solve."""

    method: str
    positions: np.ndarray        #: [P, 3] u_i(k+1), m ENU
    angles_rad: np.ndarray       #: [P] absolute angle of u_i(k+1) about the leader (from east, CCW)
    eps_p_m: float               #: eq. (56) at the result
    eps_p_initial_m: float       #: eq. (56) at the planned (uniform) VFTs
    max_violation_m: float       #: worst violation of (57a)-(57e), m (0 = all met)
    iterations: int
    solve_time_s: float
    feasible: bool               #: (57c) could be met (a UAV too far from the new circle cannot)


# ----------------------------------------------------------------------------------------
# constraints (57a)-(57e)
# ----------------------------------------------------------------------------------------
def _check_positions(problem: VfeoProblem, positions, name: str) -> np.ndarray:
    """``positions`` as a finite ``[P, 3]`` array (P of the problem), else ``ValueError``."""
    u = np.asarray(positions, dtype=np.float64)
    if u.shape != (problem.n_uavs, 3) or not np.all(np.isfinite(u)):
        raise ValueError(f"{name} must be a finite ({problem.n_uavs}, 3) array, got shape {u.shape}")
    return u


def constraint_values(problem: VfeoProblem, positions) -> dict[str, np.ndarray]:
    """Values of (57a)-(57e) at ``positions`` ``[P, 3]`` (m): equalities ``== 0``, inequalities ``>= 0``."""
    u = _check_positions(problem, positions, "positions")
    pr = problem
    iu, ju = np.triu_indices(pr.n_uavs, 1)
    return {
        "57a": np.linalg.norm(pr.centres() - u, axis=1) - pr.radius_m,
        "57b": pr.leader_pos[2] + pr.altitude_offsets_m - u[:, 2],
        "57c": pr.step_m - np.linalg.norm(u - pr.current_pos, axis=1),
        "57d": np.linalg.norm(u[iu] - u[ju], axis=1) - pr.r_min_m,
        "57e": np.linalg.norm(pr.obstacle_pos - u, axis=1) - pr.r_s_m,
    }


def max_violation(problem: VfeoProblem, positions) -> float:
    """Worst violation of (57a)-(57e) in metres (0 when all hold)."""
    c = constraint_values(problem, positions)
    eq = max(np.abs(c["57a"]).max(), np.abs(c["57b"]).max())
    ineq = max(np.clip(-c[k], 0, None).max() for k in ("57c", "57d", "57e"))
    return float(max(eq, ineq))


def eps_p_at(problem: VfeoProblem, positions) -> float:
    """eq. (56) at k+1 for the UAVs at ``positions`` flying the leader's velocity (m); the bound of
    ``problem.fusion_model`` (:func:`~companion.fusion.formation_crlb.crlb_absolute` for "absolute")."""
    bound = fc.crlb_absolute if problem.fusion_model == "absolute" else fc.crlb
    c = bound(problem.obstacle_pos, problem.obstacle_vel, positions, problem.sensor_vel(),
              problem.range_var, problem.rate_var)
    return float(fc.eps_p(c))


# ----------------------------------------------------------------------------------------
# paper: exterior penalty (59) + steepest descent
# ----------------------------------------------------------------------------------------
def penalty_objective(problem: VfeoProblem, positions, mu: float):
    """Eq. (59) ``Q(u) = eps_P + mu * sum(penalties)`` and its gradient ``[P, 3]``."""
    pr = problem
    u = np.asarray(positions, dtype=np.float64)
    if pr.fusion_model == "absolute":
        tr, g_tr = _trace_abs_and_grad(pr, u)
    else:
        tr, g_tr = fc.trace_crlb_p_and_grad(pr.obstacle_pos, pr.obstacle_vel, u, pr.sensor_vel(),
                                            pr.range_var, pr.rate_var)
    if not np.isfinite(tr) or tr <= 0:
        return np.inf, np.zeros_like(u)
    eps = np.sqrt(tr)
    val = eps
    grad = g_tr / (2.0 * eps)
    # (57a) equality
    d = u - pr.centres()
    n = np.linalg.norm(d, axis=1)
    h = n - pr.radius_m
    val += mu * np.sum(h**2)
    grad += mu * 2.0 * h[:, None] * d / np.maximum(n, 1e-12)[:, None]
    # (57b) equality
    j = pr.leader_pos[2] + pr.altitude_offsets_m - u[:, 2]
    val += mu * np.sum(j**2)
    grad[:, 2] += -mu * 2.0 * j
    # (57c) inequality
    d = u - pr.current_pos
    n = np.linalg.norm(d, axis=1)
    viol = np.clip(n - pr.step_m, 0, None)
    val += mu * np.sum(viol**2)
    grad += mu * 2.0 * viol[:, None] * d / np.maximum(n, 1e-12)[:, None]
    # (57d) pairs
    iu, ju = np.triu_indices(pr.n_uavs, 1)
    d = u[iu] - u[ju]
    n = np.linalg.norm(d, axis=1)
    viol = np.clip(pr.r_min_m - n, 0, None)
    val += mu * np.sum(viol**2)
    gp = -mu * 2.0 * viol[:, None] * d / np.maximum(n, 1e-12)[:, None]
    np.add.at(grad, iu, gp)
    np.add.at(grad, ju, -gp)
    # (57e)
    d = u - pr.obstacle_pos
    n = np.linalg.norm(d, axis=1)
    viol = np.clip(pr.r_s_m - n, 0, None)
    val += mu * np.sum(viol**2)
    grad += -mu * 2.0 * viol[:, None] * d / np.maximum(n, 1e-12)[:, None]
    return float(val), grad


def _trace_abs_and_grad(pr: VfeoProblem, u):
    """``tr CRLB_P`` of the absolute model (m^2) and its gradient w.r.t. the positions ``[P, 3]``
    (central differences, 1 mm; the paper solver's objective under ``fusion_model = "absolute"``)."""
    def tr(x):
        c = fc.crlb_absolute(pr.obstacle_pos, pr.obstacle_vel, x, pr.sensor_vel(), pr.range_var, pr.rate_var)
        return float(c[0, 0] + c[1, 1] + c[2, 2])
    f0 = tr(u)
    g = np.zeros_like(u)
    h = 1e-3
    for i in range(u.shape[0]):
        for k in range(3):
            up, dn = u.copy(), u.copy()
            up[i, k] += h
            dn[i, k] -= h
            g[i, k] = (tr(up) - tr(dn)) / (2.0 * h)
    return f0, g
