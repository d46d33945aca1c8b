"""Cost of the per-cycle algorithms against the formation size P (paper eq. 23-24 and Section IV-C).

The paper's claims (kappa-bit operation counts):

* AWPF (eq. 23) ``P (sum_l S_{l-1} S_l) kappa^2 + 14 P kappa`` and FWPF-d (eq. 24, one ``Psi_e``
  less): **linear in P**;
* TWLS fusion ``O(P D K kappa^2)``: **linear in P**;
* CRLB (eq. 48-55) ``O(D^3 kappa^3 + D P^2 kappa^2)``: up to **quadratic in P**;
* VFEO (steepest descent) ``O((D^3 eps^-2) kappa^3 + (P^2 eps^-2 + P K) D kappa^2 + P M N)``:
  **quadratic in P** (the 2-D FFTs, ``P M N``, run on the UAVs and are not timed here).

Measured: the CPU time of one call of each on one CPU thread (BLAS limited to one thread) for
P = 5 ... 50 (the minimum over ``reps`` calls after a warm-up; thread CPU time, not wall time, so that the
measurement holds on a loaded machine),
fitted to ``t = c P^b`` (:func:`sitl.reproduce.stats.power_law_fit`) with the 95 % interval of ``b``.
Geometry as ``companion.fusion.bench`` part (c): uniform VFTs on a circle that grows with P so
that neighbours keep ``r_min``; obstacle 170 m away; per-UAV variances of 20 dB.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from companion.awpf import evaluate as E
from companion.awpf import paths as AP
from companion.awpf.policy import load_policy
from companion.fusion import formation_crlb as fc
from companion.fusion import twls, vfeo, vft
from companion.fusion._blas import single_thread_blas
from companion.fusion.sensing import per_uav_variances
from companion.records import ObstacleEstimate, RangeDopplerReport
from sitl.reproduce import stats

#: Formation sizes of the measurement.
SIZES = (5, 10, 15, 20, 30, 40, 50)
#: The paper's exponent of P for each timed algorithm (the leading term).
CLAIMED_EXPONENT = {"AWPF decision (eq. 23)": 1.0, "TWLS fusion": 1.0, "CRLB (eq. 48-55)": 2.0,
                    "VFEO fast solver": 2.0}


def min_time_s(fn, reps: int) -> float:
    """Minimum CPU time (s, this thread: ``time.thread_time``, so time the scheduler gives other
    processes on a loaded machine is not counted) of ``fn()`` over ``reps`` calls after one warm-up."""
    fn()
    best = np.inf
    for _ in range(reps):
        t0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t0)
    return float(best)


@dataclass
class CostCurve:
    """Measured seconds per call against P for one algorithm and the fitted power law."""

    name: str
    sizes: tuple
    time_s: list = field(default_factory=list)
    exponent: stats.Interval | None = None
    claimed: float = float("nan")


def _geometry(p: int, rng):
    radius = max(20.0, 1.5 * p * vfeo.R_MIN_M / (2 * np.pi))
    lp = np.array([0.0, 0.0, 100.0])
    lv = np.array([16.0, 0.0, 0.0])
    ang = vft.uniform_angles(p) + 0.1
    U = vft.vft_positions(lp, radius, ang)
    U[:, 2] += np.where(np.arange(p) % 2 == 0, 1.5, -1.5) * (np.arange(p) > 0)
    Ud = np.tile(lv, (p, 1))
    s = lp + np.array([150.0, 60.0, 50.0])
    sd = np.array([-3.0, 3.0, 1.0])
    return radius, lp, lv, ang, U, Ud, s, sd


def measure(sizes=SIZES, reps: int = 20, reps_vfeo: int = 3, seed: int = 0) -> list[CostCurve]:
    """The four :data:`CLAIMED_EXPONENT` curves over ``sizes``."""
    rng = np.random.default_rng(seed)
    rv, vv = per_uav_variances(20.0)
    pol = load_policy("paper")
    actor = E.actor_fn(pol.actor)
    curves = {n: CostCurve(n, tuple(sizes), claimed=c) for n, c in CLAIMED_EXPONENT.items()}
    with single_thread_blas():
        for p in sizes:
            radius, lp, lv, ang, U, Ud, s, sd = _geometry(p, rng)
            r, rd = fc.ranges_and_rates(s, sd, U, Ud)
            r = r + rng.normal(size=p) * np.sqrt(rv)
            rd = rd + rng.normal(size=p) * np.sqrt(vv)
            reps_ = [RangeDopplerReport(uav_id=i + 1, time_s=0.0, range_m=r[i], range_rate_mps=rd[i], range_var_m2=rv,
                                        range_rate_var_m2ps2=vv, snr_db=20.0, sensor_position_enu_m=U[i],
                                        sensor_velocity_enu_mps=Ud[i]) for i in range(p)]
            prior = ObstacleEstimate(time_s=0.0, position_enu_m=s + 0.5, velocity_enu_mps=sd, covariance=np.eye(6))
            rvp, vvp = np.full(p, rv), np.full(p, vv)
            obs = np.zeros((p, 13), dtype=np.float32)
            betas = AP.uniform_betas(p)

            def awpf_step():
                AP.vft_positions(lp, betas, radius)
                actor(obs)

            prob = vfeo.VfeoProblem(obstacle_pos=s + sd, obstacle_vel=sd, leader_pos=lp + lv, leader_vel=lv,
                                    current_pos=U, range_var=rvp, rate_var=vvp, radius_m=radius)
            curves["AWPF decision (eq. 23)"].time_s.append(min_time_s(awpf_step, reps))
            curves["TWLS fusion"].time_s.append(min_time_s(lambda: twls.fuse_reports(reps_, prior), reps))
            curves["CRLB (eq. 48-55)"].time_s.append(min_time_s(lambda: fc.crlb(s, sd, U, Ud, rvp, vvp), reps))
            curves["VFEO fast solver"].time_s.append(min_time_s(lambda: vfeo.solve_fast(prob, ang), reps_vfeo))
    for c in curves.values():
        c.exponent, _ = stats.power_law_fit(c.sizes, c.time_s)
    return list(curves.values())
