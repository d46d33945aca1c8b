"""Referee and metrics of a flown mission (:class:`sitl.mission.record.MissionRecord`).

Collision: the one referee, :mod:`sitl.referee` (also the world process's): UAV ``i`` collides
with obstacle ``o`` when their distance falls below ``collision_distance = obstacle radius + UAV
half span`` (paper scenario: 1.0 m + 1.4478 m = 2.4478 m). Distances are checked BETWEEN control
samples too: within each cycle both bodies move on straight lines (exact for the ``paper``
kinematics, whose position update is ``u + v dt``; the obstacles are constant-velocity), and the
closest approach of that relative motion is used.
Inter-UAV distances (eq. 15, ``>= r_min``) are checked the same way, in the
following phase (from the first sample at which every UAV's following error is
below 3 m, Section VI-A).

Following error: eq. (13) against the NOMINAL (uniform) VFTs, so VFEO and
avoidance manoeuvres show as error, as in the paper's Fig. 15/17.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl import referee

FOLLOWING_THRESHOLD_M = 3.0
#: Pre-avoidance level: max formation error over this many seconds before an avoidance episode.
PRE_WINDOW_S = 10.0
#: VFEO reshaping this long before an avoidance episode counts as part of the disturbance, s.
DISTURBANCE_LOOKBACK_S = 30.0
#: An error is "back to the pre-avoidance level" when <= pre level + max(RECOVERY_TOL_M, RECOVERY_TOL_REL * pre level).
RECOVERY_TOL_M = 0.1
RECOVERY_TOL_REL = 0.1


def following_error(rec) -> np.ndarray:
    """Eq. (13) per UAV and sample, ``[T+1, P]`` m, against the nominal VFTs."""
    return np.linalg.norm(rec["uav_pos_enu_m"] - rec["vft_nominal_enu_m"], axis=2)


def following_phase_start(rec, threshold_m: float = FOLLOWING_THRESHOLD_M) -> int | None:
    """First sample at which every UAV's following error is below ``threshold_m``."""
    e = following_error(rec).max(axis=1)
    hit = np.flatnonzero(e < threshold_m)
    return int(hit[0]) if hit.size else None


def obstacle_min_distances(rec) -> np.ndarray:
    """Minimum distance of every UAV to every obstacle over the mission, ``[O, P]`` m (inf if never
    present), including the closest approach between samples (:func:`sitl.referee.obstacle_min_distances`)."""
    return referee.obstacle_min_distances(rec["uav_pos_enu_m"], rec["obstacle_pos_enu_m"], rec["time_s"],
                                          record_motion(rec.meta))


def record_motion(meta: dict) -> referee.ObstacleMotion:
    """The obstacles' constant-velocity motion of a runner record's ``meta`` (for the referee)."""
    obs = meta["obstacles"]
    return referee.ObstacleMotion.of([o["velocity_enu_mps"] for o in obs] or np.zeros((0, 3)),
                                     [o["appear_s"] for o in obs], [o["disappear_s"] for o in obs])


def collision_distances(rec) -> np.ndarray:
    """``[O, P]`` collision distance = obstacle radius + UAV half span, m."""
    return referee.collision_distance_m([o["radius_m"] for o in rec.meta["obstacles"]], rec.meta["half_span_m"])


def inter_uav_min_distance(rec, start: int | None = None) -> tuple[float, tuple[int, int]]:
    """Minimum pairwise UAV distance from sample ``start`` (default: following-phase start) with
    the between-sample closest approach (:func:`sitl.referee.inter_uav_min_distance`); returns
    ``(m, (i, j))`` (UAV indices)."""
    start = following_phase_start(rec) if start is None else start
    if start is None:
        return float("inf"), (-1, -1)
    return referee.inter_uav_min_distance(rec["uav_pos_enu_m"], start)


@dataclass(frozen=True)
class AvoidanceEpisode:
    """One contiguous stretch of cycles with avoidance active for some UAV."""

    start_s: float
    end_s: float                  #: first sample after the last active cycle
    max_error_m: float            #: max formation following error during [start, end]
    pre_level_m: float            #: max formation error over PRE_WINDOW_S before the disturbance
                                  #: (the episode or an earlier VFEO reshaping within 30 s)
    recovered_s: float            #: seconds after end until error <= pre level + max(0.1 m, 10 %) (nan: never)


def avoidance_episodes(rec, merge_gap_s: float = 3.0) -> list[AvoidanceEpisode]:
    """Avoidance episodes (active cycles merged across gaps <= ``merge_gap_s``) with their errors."""
    t = rec["time_s"]
    dt = float(t[1] - t[0])
    act = rec["avoid_active"].any(axis=1)
    e = following_error(rec).max(axis=1)
    idx = np.flatnonzero(act)
    if idx.size == 0:
        return []
    groups = [[idx[0], idx[0]]]
    for k in idx[1:]:
        if (k - groups[-1][1]) * dt <= merge_gap_s:
            groups[-1][1] = k
        else:
            groups.append([k, k])
    out = []
    for a, b in groups:
        end = b + 1
        n_pre = int(round(PRE_WINDOW_S / dt))
        # pre-avoidance level: the PRE_WINDOW_S before the first disturbance (VFEO reshaping within
        # DISTURBANCE_LOOKBACK_S before the episode, else the episode start)
        vf = np.flatnonzero(rec["vfeo_triggered"][max(a - int(round(DISTURBANCE_LOOKBACK_S / dt)), 0):a])
        stop = a if vf.size == 0 else max(a - int(round(DISTURBANCE_LOOKBACK_S / dt)), 0) + int(vf[0])
        pre = e[max(stop - n_pre, 0):stop]
        pre_level = float(pre.max()) if pre.size else float(e[a])
        after = np.flatnonzero(e[end:] <= pre_level + max(RECOVERY_TOL_M, RECOVERY_TOL_REL * pre_level))
        rec_s = float(after[0] * dt) if after.size else float("nan")
        out.append(AvoidanceEpisode(float(t[a]), float(t[min(end, len(t) - 1)]), float(e[a:end + 1].max()),
                                    pre_level, rec_s))
    return out


@dataclass(frozen=True)
class VfeoEvent:
    """A cycle with predicted eps_P(k+1) > zeta and what followed."""

    time_s: float
    obstacle: str
    predicted_eps_p_m: float      #: at the nominal VFTs
    triggered: bool               #: VFEO ran (False: gated out)
    vfeo_eps_p_m: float           #: eps_P at VFEO's optimum
    actual_error_next_m: float    #: |estimate - truth| at k+1 (fresh fix; nan if none)
    below_zeta: bool
    fix_eps_p_m: float = float("nan")     #: eq. (56) of the fix at k+1: sqrt(tr CRLB_P) at the actual geometry
    p_below_zeta: float = float("nan")    #: P(|e| < zeta) for e ~ N(0, CRLB_P of the fix at k+1)


#: Samples of the deterministic Monte Carlo in :func:`prob_error_below` (+-0.4 % at p = 0.5, 1 sigma).
PROB_SAMPLES = 16384


def prob_error_below(cov_pos_m2, zeta_m: float, n: int = PROB_SAMPLES) -> float:
    """``P(|e| < zeta)`` for a position error ``e ~ N(0, C)`` (``C`` ``[3, 3]`` m^2): the fraction of
    single fixes an unbiased efficient estimator with covariance ``C`` (the CRLB) puts within
    ``zeta`` of the truth. ``|e|^2 = sum lambda_i chi^2_1``; evaluated by a fixed-seed Monte Carlo
    (deterministic). NaN for a non-finite ``C``. E.g. isotropic with ``eps_P = sqrt(tr C) = zeta``:
    ``P(chi^2_3 < 3) = 0.608``."""
    c = np.asarray(cov_pos_m2, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        return float("nan")
    lam = np.clip(np.linalg.eigvalsh(0.5 * (c + c.T)), 0.0, None)
    z = np.random.default_rng(20240).standard_normal((n, 3))
    return float(np.mean((z**2 @ lam) < zeta_m**2))


def vfeo_events(rec) -> list[VfeoEvent]:
    """Every cycle with predicted eps_P(k+1) > zeta (VFEO run or gated), with the actual error at k+1."""
    z = rec.meta["zeta_m"]
    names = [o["name"] for o in rec.meta["obstacles"]]
    out = []
    pe = rec["predicted_eps_p_m"]
    for k in np.flatnonzero(np.nan_to_num(pe, nan=-1.0) > z):
        if k + 1 >= len(pe):
            continue
        errs = np.linalg.norm(rec["est_pos_enu_m"][k + 1] - rec["obstacle_pos_enu_m"][k + 1], axis=1)
        fresh = rec["est_fresh"][k + 1]
        ok = np.flatnonzero(fresh & np.isfinite(errs))
        o = int(ok[np.argmin(errs[ok])]) if ok.size else -1
        err = float(errs[o]) if o >= 0 else float("nan")
        cov = rec["est_cov_pos_m2"][k + 1, o] if o >= 0 and "est_cov_pos_m2" in rec.arrays else np.full((3, 3), np.nan)
        fe = float(np.sqrt(np.trace(cov))) if np.all(np.isfinite(cov)) else float("nan")
        out.append(VfeoEvent(float(rec["time_s"][k]), names[o] if o >= 0 else "?", float(pe[k]),
                             bool(rec["vfeo_triggered"][k]), float(rec["vfeo_eps_p_m"][k]), err,
                             bool(np.isfinite(err) and err < z), fe, prob_error_below(cov, z)))
    return out


def obstacle_errors(rec) -> np.ndarray:
    """``[T+1, O]`` |estimate - truth| of the position (m), NaN without a track."""
    return np.linalg.norm(rec["est_pos_enu_m"] - rec["obstacle_pos_enu_m"], axis=2)


@dataclass(frozen=True)
class MissionSummary:
    min_obstacle_distance_m: np.ndarray   #: [O, P]
    collision_distance_m: np.ndarray      #: [O, P]
    collision: bool
    inter_uav_min_m: float
    inter_uav_pair: tuple[int, int]
    following_start_s: float
    following_error_mean_m: float         #: mean over UAVs and the following phase, outside avoidance/VFEO
    episodes: tuple[AvoidanceEpisode, ...]
    vfeo: tuple[VfeoEvent, ...]


def summarize(rec) -> MissionSummary:
    dmin = obstacle_min_distances(rec)
    cd = collision_distances(rec)
    k0 = following_phase_start(rec)
    iu, pair = inter_uav_min_distance(rec, k0)
    e = following_error(rec)
    mask = np.ones(len(e), dtype=bool)
    if k0 is not None:
        mask[:k0] = False
    act = np.concatenate([rec["avoid_active"].any(axis=1), [False]]) | rec["vfeo_triggered"]
    mask &= ~act
    return MissionSummary(dmin, cd, bool(np.any(dmin <= cd)), iu, pair,
                          float("nan") if k0 is None else float(rec["time_s"][k0]),
                          float(e[mask].mean()) if mask.any() else float("nan"),
                          tuple(avoidance_episodes(rec)), tuple(vfeo_events(rec)))


def nees(rec, obstacle: int, window=(0, None)) -> np.ndarray:
    """Normalised estimation error squared ``e^T C^-1 e`` of the fresh fixes of ``obstacle`` on the
    samples ``window`` (``C``: the fix's position covariance = CRLB at the geometry). For a
    consistent, efficient estimator it is chi^2_3 distributed (mean 3). ``[n]``."""
    if "est_cov_pos_m2" not in rec.arrays:
        return np.zeros(0)
    sl = slice(*window)
    e = (rec["est_pos_enu_m"][sl, obstacle] - rec["obstacle_pos_enu_m"][sl, obstacle])
    c = rec["est_cov_pos_m2"][sl, obstacle]
    ok = rec["est_fresh"][sl, obstacle] & np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(c), axis=(1, 2))
    out = []
    for ei, ci in zip(e[ok], c[ok]):
        try:
            out.append(float(ei @ np.linalg.solve(ci, ei)))
        except np.linalg.LinAlgError:
            continue
    return np.asarray(out)
