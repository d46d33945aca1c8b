"""Where a mission's following error comes from (issue 15 item "following error 3 m or less in the
following phase"): the summary's following-phase figure split by axis, with the definition spelled out.

Following phase (the one definition, :func:`sitl.mission.summary.summarize`): from the first sample at
which every present UAV is within ``FOLLOWING_THRESHOLD_M`` = 3 m of its VFT (the initial join is
before it), over the present UAVs, leaving out the samples at which any UAV's avoidance is active
(``avoid_active``, the companions' own flag) and the VFEO event instants (the MUAV's ``vfeo`` events).
All of it comes from the record's own mode / avoidance fields, not from the obstacles' truth.

:func:`breakdown` adds, over the same samples: the error split into along-track (the UAV's horizontal
ground velocity direction), cross-track (horizontal, left positive) and vertical (up) components of
``u - VFT`` (their RMS and mean), the horizontal-only mean, and the phase mean with a rejoin margin
after every avoidance interval (``rejoin_s``: samples within that many seconds after an avoidance
interval ends are also left out), to show how much the avoidance recoveries weigh. ENU m.

``python -m sitl.mission.following_breakdown RUN_DIR ...`` prints one row per run (a mesh run folder
or a runner record); pure apart from loading.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass

import numpy as np

from sitl.mission.schema import load_run
from sitl.mission.summary import FOLLOWING_THRESHOLD_M


@dataclass(frozen=True)
class FollowingBreakdown:
    """Following-phase statistics of one run (m; module docstring)."""

    start_s: float | None           #: following phase start (None: never all within 3 m)
    samples: int                    #: UAV samples in the phase (the mean's denominator)
    mean_m: float                   #: the summary's following_error_mean_m
    mean_horizontal_m: float        #: mean |(u - VFT)_horizontal|
    rms_along_m: float
    rms_cross_m: float
    rms_up_m: float
    mean_along_m: float             #: > 0: the UAV ahead of its VFT
    mean_up_m: float                #: > 0: above it
    mean_rejoin_excluded_m: float   #: mean without ``rejoin_s`` after each avoidance interval
    rejoin_s: float


def phase_mask(time_s, following_error_m, present, avoid_active, vfeo_times_s,
               threshold_m: float = FOLLOWING_THRESHOLD_M) -> tuple[np.ndarray, int]:
    """``(sel [T] bool, start index)``: the following-phase samples of the module docstring (start = T:
    never). The same arithmetic as :func:`sitl.mission.summary.summarize`."""
    t = np.asarray(time_s, dtype=np.float64)
    fe, pres = np.asarray(following_error_m, dtype=np.float64), np.asarray(present, dtype=bool)
    with np.errstate(invalid="ignore"):
        ok = np.where(pres, fe < threshold_m, True).all(axis=1) & pres.any(axis=1)
    start = int(np.argmax(ok)) if ok.any() else len(t)
    vt = {round(float(x), 6) for x in vfeo_times_s}
    sel = np.zeros(len(t), dtype=bool)
    sel[start:] = True
    sel &= ~np.asarray(avoid_active, dtype=bool).any(axis=1) & ~np.array([round(float(x), 6) in vt for x in t])
    return sel, start


def breakdown(time_s, uav_pos_enu_m, uav_vel_enu_mps, vft_enu_m, present, avoid_active, vfeo_times_s,
              rejoin_s: float = 10.0) -> FollowingBreakdown:
    """:class:`FollowingBreakdown` of one run's arrays (``[T]``, ``[T, P, 3]``, ``[T, P]``; ENU m, m/s)."""
    t = np.asarray(time_s, dtype=np.float64)
    e = np.asarray(uav_pos_enu_m, dtype=np.float64) - np.asarray(vft_enu_m, dtype=np.float64)
    fe = np.linalg.norm(e, axis=2)
    pres = np.asarray(present, dtype=bool)
    act = np.asarray(avoid_active, dtype=bool)
    sel, start = phase_mask(t, fe, pres, act, vfeo_times_s)
    v = np.asarray(uav_vel_enu_mps, dtype=np.float64)[..., :2]
    n = np.linalg.norm(v, axis=2, keepdims=True)
    d = np.divide(v, n, out=np.zeros_like(v), where=n > 1e-9)
    along = (e[..., :2] * d).sum(axis=2)
    cross = e[..., 1] * d[..., 0] - e[..., 0] * d[..., 1]
    m = sel[:, None] & pres & np.isfinite(fe)
    any_act = act.any(axis=1)
    ends = t[1:][any_act[:-1] & ~any_act[1:]]                 # first sample after each avoidance interval
    after = np.zeros(len(t), dtype=bool)
    for t_end in ends:
        after |= (t >= t_end) & (t < t_end + rejoin_s)
    m2 = m & ~after[:, None]
    f = lambda x, mask: float(np.mean(x[mask])) if mask.any() else math.nan        # noqa: E731
    r = lambda x: float(np.sqrt(np.mean(x[m] ** 2))) if m.any() else math.nan       # noqa: E731
    return FollowingBreakdown(start_s=float(t[start]) if start < len(t) else None, samples=int(m.sum()),
                              mean_m=f(fe, m), mean_horizontal_m=f(np.hypot(along, cross), m),
                              rms_along_m=r(along), rms_cross_m=r(cross), rms_up_m=r(e[..., 2]),
                              mean_along_m=f(along, m), mean_up_m=f(e[..., 2], m),
                              mean_rejoin_excluded_m=f(fe, m2), rejoin_s=float(rejoin_s))


def run_breakdown(run_dir, rejoin_s: float = 10.0) -> FollowingBreakdown:
    """:func:`breakdown` of a run folder (:func:`sitl.mission.schema.load_run`)."""
    run = load_run(run_dir)
    a = run.arrays
    vfeo = [e["time_s"] for e in run.events if e.get("kind") == "vfeo"]
    return breakdown(a["time_s"], a["uav_pos_enu_m"], a["uav_vel_enu_mps"], a["vft_enu_m"], a["present"],
                     a["avoid_active"], vfeo, rejoin_s)


def table(rows: list[tuple[str, FollowingBreakdown]]) -> str:
    """Markdown, one line per (name, breakdown)."""
    lines = ["| run | phase from s | mean m | horizontal mean m | RMS along / cross / up m | mean along / up m | "
             "mean without rejoin m |", "|---|---:|---:|---:|---|---|---:|"]
    for name, b in rows:
        lines.append(f"| {name} | {b.start_s} | {b.mean_m:.3f} | {b.mean_horizontal_m:.3f} | {b.rms_along_m:.2f} / "
                     f"{b.rms_cross_m:.2f} / {b.rms_up_m:.2f} | {b.mean_along_m:+.2f} / {b.mean_up_m:+.2f} | "
                     f"{b.mean_rejoin_excluded_m:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.mission.following_breakdown", description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="mission run folders")
    ap.add_argument("--rejoin-s", type=float, default=10.0)
    a = ap.parse_args(argv)
    rows = []
    for d in a.runs:
        try:
            rows.append((d, run_breakdown(d, a.rejoin_s)))
        except (OSError, KeyError, ValueError) as exc:
            print(f"error: {d}: {exc}", file=sys.stderr)
            return 2
    print(table(rows))
    return 0


__all__ = ["FollowingBreakdown", "asdict", "breakdown", "main", "phase_mask", "run_breakdown", "table"]

if __name__ == "__main__":
    sys.exit(main())
