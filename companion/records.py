"""Typed records that cross process and module boundaries.

All vectors are ENU, metres and metres per second, ``float64``. Records are
frozen; constructors validate shapes and finiteness and raise ``ValueError``
naming the offending field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _vec3(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    a = a.copy()
    a.flags.writeable = False
    return a


def _finite(name: str, value: float, *, positive: bool = False, nonneg: bool = False) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v}")
    if nonneg and v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v}")
    return v


@dataclass(frozen=True)
class UavState:
    """Navigation state of one UAV as its GPS/INS reports it (Section II-B)."""

    uav_id: int
    time_s: float
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_enu_m", _vec3("position_enu_m", self.position_enu_m))
        object.__setattr__(self, "velocity_enu_mps", _vec3("velocity_enu_mps", self.velocity_enu_mps))
        _finite("time_s", self.time_s)


@dataclass(frozen=True)
class RangeDopplerReport:
    """One UAV's ISAC estimate of the obstacle (eq. 29-30 or the refined estimator).

    ``range_rate_mps`` is d(range)/dt: positive when the obstacle recedes. The
    paper's radial velocity ``r_dot`` (eq. 26, ``f_d = 2 r_dot f_c / c``) is the
    same quantity. Variances are the estimator's own figures (CRLB at the
    estimated SNR for ``refined``; the quantisation variance for ``paper``).
    The sensing UAV's own position and velocity at the sensing instant travel
    with the report because the fusion (eq. 40-47) needs them.
    """

    uav_id: int
    time_s: float
    range_m: float
    range_rate_mps: float
    range_var_m2: float
    range_rate_var_m2ps2: float
    snr_db: float
    sensor_position_enu_m: np.ndarray
    sensor_velocity_enu_mps: np.ndarray
    estimator: str = "refined"

    def __post_init__(self) -> None:
        _finite("time_s", self.time_s)
        _finite("range_m", self.range_m, nonneg=True)
        _finite("range_rate_mps", self.range_rate_mps)
        _finite("range_var_m2", self.range_var_m2, positive=True)
        _finite("range_rate_var_m2ps2", self.range_rate_var_m2ps2, positive=True)
        _finite("snr_db", self.snr_db)
        object.__setattr__(self, "sensor_position_enu_m",
                           _vec3("sensor_position_enu_m", self.sensor_position_enu_m))
        object.__setattr__(self, "sensor_velocity_enu_mps",
                           _vec3("sensor_velocity_enu_mps", self.sensor_velocity_enu_mps))


#: Statuses of an :class:`ObstacleEstimate` (the mesh codes them by this order: append only).
ESTIMATE_STATUSES: tuple[str, ...] = ("ok", "degenerate", "predicted", "unobservable", "ambiguous")


@dataclass(frozen=True)
class ObstacleEstimate:
    """Fused obstacle state o = [s; s_dot] (eq. 17) with its covariance.

    ``covariance`` is ``[6, 6]`` in (m, m/s) ENU ordering ``[sx, sy, sz, vx, vy, vz]``.
    ``status`` is one of ``"ok"``, ``"degenerate"`` (rank loss / near-coplanar,
    estimate still returned), ``"predicted"`` (propagated with eq. 17, no fresh
    fix), ``"unobservable"``, ``"ambiguous"`` (the formation-plane mirror image fits
    the data and the prior about as well: the estimate is the likelier hypothesis and
    its covariance covers the other, :mod:`companion.fusion.mirror`).
    """

    time_s: float
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    covariance: np.ndarray
    status: str = "ok"
    method: str = "twls"
    n_sensors: int = 0

    def __post_init__(self) -> None:
        _finite("time_s", self.time_s)
        object.__setattr__(self, "position_enu_m", _vec3("position_enu_m", self.position_enu_m))
        object.__setattr__(self, "velocity_enu_mps", _vec3("velocity_enu_mps", self.velocity_enu_mps))
        cov = np.asarray(self.covariance, dtype=np.float64)
        if cov.shape != (6, 6):
            raise ValueError(f"covariance must have shape (6, 6), got {cov.shape}")
        cov = cov.copy()
        cov.flags.writeable = False
        object.__setattr__(self, "covariance", cov)
        if self.status not in ESTIMATE_STATUSES:
            raise ValueError(f"status must be one of {'/'.join(ESTIMATE_STATUSES)}, got {self.status!r}")

    @property
    def state(self) -> np.ndarray:
        """``[6] float64`` obstacle state ``[s; s_dot]``."""
        return np.concatenate([self.position_enu_m, self.velocity_enu_mps])


@dataclass(frozen=True)
class FormationTargets:
    """Virtual following targets (VFTs, eq. 10-12) allocated by the MUAV.

    ``uav_ids[i]`` flies to ``targets_enu_m[i]``; ``angles_rad[i]`` is its angle
    beta_i on the formation circle. ``leader_*`` is the virtual leader's state.
    """

    time_s: float
    uav_ids: tuple[int, ...]
    targets_enu_m: np.ndarray
    angles_rad: np.ndarray
    leader_position_enu_m: np.ndarray
    leader_velocity_enu_mps: np.ndarray
    radius_m: float
    reason: str = "uniform"

    def __post_init__(self) -> None:
        _finite("time_s", self.time_s)
        t = np.asarray(self.targets_enu_m, dtype=np.float64)
        p = len(self.uav_ids)
        if t.shape != (p, 3):
            raise ValueError(f"targets_enu_m must have shape ({p}, 3), got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("targets_enu_m must be finite")
        a = np.asarray(self.angles_rad, dtype=np.float64)
        if a.shape != (p,):
            raise ValueError(f"angles_rad must have shape ({p},), got {a.shape}")
        if len(set(self.uav_ids)) != p:
            raise ValueError(f"uav_ids must be unique, got {self.uav_ids}")
        for arr, nm in ((t, "targets_enu_m"), (a, "angles_rad")):
            arr = arr.copy()
            arr.flags.writeable = False
            object.__setattr__(self, nm, arr)
        object.__setattr__(self, "uav_ids", tuple(int(i) for i in self.uav_ids))
        object.__setattr__(self, "leader_position_enu_m",
                           _vec3("leader_position_enu_m", self.leader_position_enu_m))
        object.__setattr__(self, "leader_velocity_enu_mps",
                           _vec3("leader_velocity_enu_mps", self.leader_velocity_enu_mps))
        _finite("radius_m", self.radius_m, positive=True)

    def target_of(self, uav_id: int) -> np.ndarray:
        """VFT of ``uav_id``; ``KeyError`` if it has none."""
        return self.targets_enu_m[self.uav_ids.index(uav_id)]


@dataclass(frozen=True)
class FusionDiagnostics:
    """What the MUAV's fusion (eq. 40-47) did in one cycle (``companion.fusion.twls``).

    ``method``: ``"twls-full"`` (textbook Ho & Xu), ``"twls-planar"`` (coplanar
    sensors: in-plane stage 1, out-of-plane component from r_1), ``"ml"``
    (Levenberg-Marquardt from the prior), ``"none"`` (unobservable).
    ``fim_condition`` is the condition number of the unit-diagonal-scaled FIM;
    ``flatness`` the smallest / largest singular value of the sensor offsets;
    ``elevation_rad`` the obstacle's elevation over the best-fit sensor plane seen
    from the MUAV. ``reason`` says why a fix is degenerate/unobservable. ``refined``:
    Gauss-Newton steps on eq. (49) followed TWLS (nearly coplanar formations).
    """

    method: str
    n_sensors: int
    status: str = "ok"
    fim_condition: float = float("nan")
    eps_p_m: float = float("nan")
    eps_v_mps: float = float("nan")
    planar: bool = False
    flatness: float = float("nan")
    mirror_ambiguous: bool = False
    radicand_clamped: bool = False
    elevation_rad: float = float("nan")
    stage1_condition: float = float("nan")
    iterations: int = 0
    reason: str = ""
    refined: bool = False
    model: str = "difference"               #: fusion model: "difference" (eq. 40-41) or "absolute"
    mirror_probability: float = float("nan")  #: posterior probability of the mirror hypothesis (nan: not checked)
    mirror_state: np.ndarray | None = None  #: [6] the other mirror hypothesis (m, m/s ENU) when checked
