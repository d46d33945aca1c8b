"""The one referee (ground truth only): collisions and minimum distances of a flown mission.

Used by the world process (cycle by cycle, :func:`step_obstacle_distances`) and by the metrics of
every record (whole arrays, :func:`obstacle_min_distances`, :func:`collision_hits`,
:func:`inter_uav_min_distance`), so a runner record and a mesh run get the same verdicts from the
same truth.

Between two consecutive samples ``k-1``, ``k`` both bodies are taken to move on straight lines
(exact for the ``paper`` kinematics ``u + v dt`` and the constant-velocity obstacles, eq. 17;
a chord of the JSBSim trajectory otherwise), so the relative position moves straight from
``d(k-1)`` to ``d(k)`` and the referee uses its closest approach within the segment. Where either
end is NaN (an inactive obstacle, a lost UAV) the segment is not used and the sample distance at
``k`` stands (NaN if that is NaN too), except that, given the sample times and the obstacles'
constant-velocity motion (:class:`ObstacleMotion`), an obstacle that appears or disappears within
a segment is checked over the part of the segment in which it exists.

Collision: UAV ``p`` collides with obstacle ``o`` when that distance is below
``collision distance = obstacle radius + UAV half span`` (paper scenario 1.0 + 1.4478 = 2.4478 m).

Ground impact: a UAV below :data:`GROUND_IMPACT_AGL_M` above the flat terrain (JSBSim's, at the
origin's 0 m); terminal for that UAV: no referee event for it after that sample.

Shapes: ``T`` samples, ``P`` UAVs, ``O`` obstacles; positions ENU, m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Ground impact: a UAV below this altitude above the flat terrain (JSBSim's, at the origin's 0 m)
#: has hit the ground, m.
GROUND_IMPACT_AGL_M: float = 1.0


def segment_min_distance(d0, d1) -> np.ndarray:
    """Closest approach ``|d0 + s (d1 - d0)|``, ``s in [0, 1]``, of a relative position moving
    straight from ``d0`` to ``d1`` (``[..., 3]``, m) -> ``[...]`` m (NaN where an end is NaN)."""
    d0 = np.asarray(d0, dtype=np.float64)
    w = np.asarray(d1, dtype=np.float64) - d0
    ww = np.einsum("...i,...i->...", w, w)
    with np.errstate(invalid="ignore"):
        s = np.where(ww > 0, np.clip(-np.einsum("...i,...i->...", d0, w) / np.where(ww > 0, ww, 1.0), 0.0, 1.0), 0.0)
    return np.linalg.norm(d0 + s[..., None] * w, axis=-1)


def collision_distance_m(obstacle_radius_m, half_span_m) -> np.ndarray:
    """``[O, P]`` collision distance = obstacle radius ``[O]`` + UAV half span ``[P]``, m."""
    r = np.asarray(obstacle_radius_m, dtype=np.float64).reshape(-1)
    h = np.asarray(half_span_m, dtype=np.float64).reshape(-1)
    return r[:, None] + h[None, :]


@dataclass(frozen=True)
class ObstacleMotion:
    """The constant-velocity motion of the obstacles (eq. 17), for the segments in which an obstacle
    appears or disappears between two samples: ``velocity_enu_mps`` ``[O, 3]`` m/s, presence
    ``appear_s <= t < disappear_s`` (``[O]`` s, ``inf``: never disappears)."""

    velocity_enu_mps: np.ndarray
    appear_s: np.ndarray
    disappear_s: np.ndarray

    @classmethod
    def of(cls, velocity_enu_mps, appear_s, disappear_s) -> "ObstacleMotion":
        d = [np.inf if x is None else float(x) for x in disappear_s]
        return cls(np.asarray(velocity_enu_mps, dtype=np.float64).reshape(-1, 3),
                   np.asarray(appear_s, dtype=np.float64).reshape(-1), np.asarray(d, dtype=np.float64))


def _partial(uav_prev, uav_now, obstacle_prev, obstacle_now, t_prev: float, t_now: float,
             motion: ObstacleMotion) -> np.ndarray:
    """``[O, P]`` closest approach over the part of ``[t_prev, t_now]`` in which an obstacle that is
    present at only one end exists (extrapolated from that end at its velocity); NaN elsewhere."""
    out = np.full((len(obstacle_now), len(uav_now)), np.nan)
    dt = t_now - t_prev
    if not dt > 0:
        return out
    w_u = (uav_now - uav_prev) / dt                                          # [P, 3]
    for j in range(len(obstacle_now)):
        fin0, fin1 = np.isfinite(obstacle_prev[j]).all(), np.isfinite(obstacle_now[j]).all()
        if fin0 == fin1:
            continue
        if fin0:                         # disappears within: [t_prev, min(t_now, disappear)]
            a, b = t_prev, min(t_now, motion.disappear_s[j])
            ref, t_ref = obstacle_prev[j], t_prev
        else:                            # appears within: [max(t_prev, appear), t_now]
            a, b = max(t_prev, motion.appear_s[j]), t_now
            ref, t_ref = obstacle_now[j], t_now
        if not b >= a:
            continue
        v = motion.velocity_enu_mps[j]
        da = (uav_prev + w_u * (a - t_prev)) - (ref + v * (a - t_ref))       # [P, 3]
        db = (uav_prev + w_u * (b - t_prev)) - (ref + v * (b - t_ref))
        out[j] = segment_min_distance(da, db)
    return out


def step_obstacle_distances(uav_prev, obstacle_prev, uav_now, obstacle_now, t_prev_s: float | None = None,
                            t_now_s: float | None = None, motion: ObstacleMotion | None = None) -> np.ndarray:
    """``[O, P]`` minimum UAV-obstacle distance over the segment from the previous sample to this one
    (UAV positions ``[P, 3]``, obstacle positions ``[O, 3]``; ``None`` previous = first sample: the
    sample distance). Where the segment has a NaN end, the sample distance now; with the sample
    times and the obstacles' ``motion``, an obstacle that appears or disappears within the segment
    is checked over the part of it in which it exists (module docstring)."""
    un = np.asarray(uav_now, dtype=np.float64)
    on = np.asarray(obstacle_now, dtype=np.float64)
    d1 = on[:, None, :] - un[None, :, :]
    now = np.linalg.norm(d1, axis=-1)
    if uav_prev is None or obstacle_prev is None:
        return now
    up, op = np.asarray(uav_prev, dtype=np.float64), np.asarray(obstacle_prev, dtype=np.float64)
    seg = segment_min_distance(op[:, None, :] - up[None, :, :], d1)
    out = np.where(np.isfinite(seg), seg, now)
    if motion is not None and t_prev_s is not None and t_now_s is not None:
        part = _partial(up, un, op, on, float(t_prev_s), float(t_now_s), motion)
        out = np.where(np.isfinite(part), np.fmin(part, out), out)
    return out


def obstacle_distances(uav_pos_enu_m, obstacle_pos_enu_m, time_s=None, motion: ObstacleMotion | None = None
                       ) -> np.ndarray:
    """``[T, O, P]``: row 0 the sample distance, row ``k >= 1`` :func:`step_obstacle_distances` of
    the segment ``(k-1, k]`` (UAVs ``[T, P, 3]``, obstacles ``[T, O, 3]``, m; ``time_s`` ``[T]`` and
    ``motion`` for the segments in which an obstacle appears or disappears)."""
    u = np.asarray(uav_pos_enu_m, dtype=np.float64)
    o = np.asarray(obstacle_pos_enu_m, dtype=np.float64)
    T, O, P = len(u), o.shape[1] if o.ndim == 3 else 0, u.shape[1] if u.ndim == 3 else 0
    out = np.full((T, O, P), np.nan)
    t = None if time_s is None else np.asarray(time_s, dtype=np.float64)
    for k in range(T):
        out[k] = step_obstacle_distances(u[k - 1] if k else None, o[k - 1] if k else None, u[k], o[k],
                                         t[k - 1] if k and t is not None else None,
                                         t[k] if t is not None else None, motion)
    return out


def obstacle_min_distances(uav_pos_enu_m, obstacle_pos_enu_m, time_s=None,
                           motion: ObstacleMotion | None = None) -> np.ndarray:
    """``[O, P]`` minimum distance of every UAV to every obstacle over the mission, between samples
    included, m (``inf`` where never both present); ``time_s``/``motion``: :func:`obstacle_distances`."""
    d = obstacle_distances(uav_pos_enu_m, obstacle_pos_enu_m, time_s, motion)
    if not len(d):
        return np.full(d.shape[1:], np.inf)
    return np.min(np.where(np.isfinite(d), d, np.inf), axis=0)


def collision_hits(uav_pos_enu_m, obstacle_pos_enu_m, collision_distance, time_s=None,
                   motion: ObstacleMotion | None = None) -> np.ndarray:
    """``[N, 3]`` int rows ``(k, o, p)``: every segment ``(k-1, k]`` (``k = 0``: the sample) in which
    UAV ``p`` comes closer to obstacle ``o`` than ``collision_distance`` ``[O, P]`` m (time order)."""
    d = obstacle_distances(uav_pos_enu_m, obstacle_pos_enu_m, time_s, motion)
    if d.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    with np.errstate(invalid="ignore"):
        return np.argwhere(d < np.asarray(collision_distance, dtype=np.float64)[None])


def inter_uav_min_distance(uav_pos_enu_m, start: int = 0) -> tuple[float, tuple[int, int]]:
    """Minimum pairwise UAV distance from sample ``start`` on (the sample ``start`` and every segment
    after it, closest approach included; a segment with a NaN end falls back to the sample distance
    at its end). ``uav_pos_enu_m`` ``[T, P, 3]`` m. Returns ``(m, (i, j))`` with UAV indices
    ``i < j``; ``(inf, (-1, -1))`` with fewer than two UAVs or no sample."""
    u = np.asarray(uav_pos_enu_m, dtype=np.float64)
    if u.ndim != 3 or u.shape[1] < 2 or start >= len(u):
        return float("inf"), (-1, -1)
    iu, ju = np.triu_indices(u.shape[1], 1)
    rel = u[start:, iu] - u[start:, ju]                          # [T', pairs, 3]
    now = np.linalg.norm(rel, axis=-1)
    rows = [now[:1]]
    if len(rel) > 1:
        seg = segment_min_distance(rel[:-1], rel[1:])
        rows.append(np.where(np.isfinite(seg), seg, now[1:]))
    d = np.concatenate(rows, axis=0)
    d = np.where(np.isfinite(d), d, np.inf).min(axis=0)          # [pairs]
    best = int(np.argmin(d))
    if not np.isfinite(d[best]):
        return float("inf"), (-1, -1)
    return float(d[best]), (int(iu[best]), int(ju[best]))


def ground_impacts(pos_enu_m, limit_agl_m: float = GROUND_IMPACT_AGL_M) -> np.ndarray:
    """Rows of ``pos_enu_m`` ``[P, 3]`` (ENU m, NaN rows: not present) whose altitude above the flat
    terrain (``U``; JSBSim's terrain is at the origin's 0 m) is below ``limit_agl_m``; ``[n]`` int."""
    p = np.asarray(pos_enu_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.flatnonzero(np.isfinite(p[:, 2]) & (p[:, 2] < limit_agl_m))


def first_ground_impact(uav_pos_enu_m, limit_agl_m: float = GROUND_IMPACT_AGL_M) -> np.ndarray:
    """``[P]`` int: the first sample of each UAV's ground impact (:func:`ground_impacts`), ``T`` if none
    (``uav_pos_enu_m`` ``[T, P, 3]`` m)."""
    u = np.asarray(uav_pos_enu_m, dtype=np.float64)
    if u.ndim != 3:
        return np.zeros(0, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        low = np.isfinite(u[..., 2]) & (u[..., 2] < limit_agl_m)             # [T, P]
    return np.where(low.any(axis=0), np.argmax(low, axis=0), len(u))
