"""Campaign statistics (pure): Wilson score intervals, mean +- t confidence intervals, per-point aggregates."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

#: two-sided 95 %: z = Phi^-1(0.975)
Z95: float = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson 1927; Newcombe 1998, method 3, no
    continuity correction)::

        centre = (p + z^2 / 2n) / (1 + z^2 / n),   half = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2)

    with ``p = k / n``. ``k`` successes of ``n`` trials (integers, 0 <= k <= n); returns ``(lo, hi)``
    in [0, 1]; ``(nan, nan)`` for ``n = 0``. Unlike the normal (Wald) interval it is not empty at
    ``k = 0``: 0 collisions in 20 missions gives [0, 0.161]."""
    k, n = int(k), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, math.nan
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)         # exact bounds at k = 0 and k = n (no rounding)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def mean_ci(x, level: float = 0.95) -> tuple[float, float, int]:
    """``(mean, half-width, n)`` of the finite values of ``x``: half-width ``t_{n-1, (1+level)/2} s / sqrt(n)``
    (Student t, sample standard deviation ``s``); half-width NaN for n < 2, mean NaN for n = 0."""
    v = np.asarray(x, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return math.nan, math.nan, 0
    m = float(v.mean())
    if n < 2:
        return m, math.nan, 1
    half = float(sps.t.ppf(0.5 + level / 2.0, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return m, half, n


#: aggregate fields, in table order (then the point's ``param.<path>`` columns)
AGG_FIELDS = ("point_id", "point_index", "sweep", "missions", "trials", "failed", "collisions", "p_collision",
              "p_collision_lo", "p_collision_hi", "losses", "p_loss", "p_loss_lo", "p_loss_hi",
              "following_error_mean_m", "following_error_ci95_m", "following_n", "min_obstacle_distance_m",
              "min_inter_uav_distance_m", "wall_s_mean")


def aggregate(rows: list[dict], param_columns: list[str]) -> list[dict]:
    """One aggregate per point (in point order) of mission rows (:func:`sitl.campaign.rows.summary_row`).

    ``trials``: missions that ran to a verdict (not ``failed: ...``, not interrupted); the collision and
    UAV-loss probabilities are over the trials with their Wilson 95 % intervals. Following error:
    mean +- 95 % t-interval of the per-mission means (missions that reached the following phase).
    Distances: the minimum over the point's missions."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["point_id"], []).append(r)
    out = []
    for pid, rs in sorted(by.items(), key=lambda kv: kv[1][0]["point_index"]):
        trials = [r for r in rs if not str(r["status"]).startswith("failed") and r["status"] != "interrupted"]
        n = len(trials)
        kc = sum(bool(r["collision"]) for r in trials)
        kl = sum(bool(r["uav_lost"]) for r in trials)
        clo, chi = wilson_interval(kc, n)
        llo, lhi = wilson_interval(kl, n)
        fm, fh, fn = mean_ci([r["following_error_mean_m"] for r in trials])
        obs = np.array([r["min_obstacle_distance_m"] for r in trials], dtype=np.float64)
        inter = np.array([r["min_inter_uav_distance_m"] for r in trials], dtype=np.float64)
        wall = np.array([r["wall_s"] for r in rs], dtype=np.float64)
        agg = {"point_id": pid, "point_index": rs[0]["point_index"], "sweep": rs[0]["sweep"], "missions": len(rs),
               "trials": n, "failed": len(rs) - n, "collisions": kc, "p_collision": kc / n if n else math.nan,
               "p_collision_lo": clo, "p_collision_hi": chi, "losses": kl, "p_loss": kl / n if n else math.nan,
               "p_loss_lo": llo, "p_loss_hi": lhi, "following_error_mean_m": fm, "following_error_ci95_m": fh,
               "following_n": fn,
               "min_obstacle_distance_m": float(np.nanmin(obs)) if np.isfinite(obs).any() else math.nan,
               "min_inter_uav_distance_m": float(np.nanmin(inter)) if np.isfinite(inter).any() else math.nan,
               "wall_s_mean": float(np.nanmean(wall)) if np.isfinite(wall).any() else math.nan}
        for c in param_columns:
            agg[c] = rs[0].get(c)
        out.append(agg)
    return out
