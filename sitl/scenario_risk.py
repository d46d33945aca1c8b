"""Does a scenario's obstacle force a collision? The rule of the randomised tier (pure).

The generator (:mod:`sitl.scenario_gen`) marks an obstacle *unavoidable* when no path follower,
however good, could miss it with the sensing the pipeline has; the randomised tier then allows a
collision with that obstacle and with no other. Between "clearly unavoidable" and "clearly
avoidable" lies a band where the outcome depends on the avoidance law's tuning rather than on
physics; the generator does not produce scenarios in that band (it draws again).

Per obstacle ``o`` and UAV ``i`` (every quantity along the NOMINAL flight: each UAV on its
uniform VFT of eq. 10-12 plus the scenario's altitude offsets, the obstacle on its straight line;
the truth is used here because this is the referee's side, never the pipeline's):

* ``c = radius_o + half_span_i``: the collision distance (the referee's, ``sitl.mission.metrics``);
  ``m0``: the nominal miss distance (closest approach of obstacle and VFT while the obstacle is
  present), at ``t_cpa``.
* clear: ``m0 >= c + CLEAR_MARGIN_M`` - the UAV need not react at all.
* ``t_det``: the first sensing instant ``k period_s >= appear_s`` at which at least
  ``MIN_REPORTS`` = 5 UAVs (a first fix, without a prior, needs 5 range / range-rate reports:
  ``companion.fusion.twls.fuse_reports`` - "need 5 for TWLS, 4 with a prior for ML"; fewer never
  start a track) are inside ``REGION_MARGIN`` of the DM-RS unambiguous range and range-rate region and
  have a model SNR at least ``DETECT_MARGIN_DB`` above ``sensing.min_snr_db``.
  ``tau = t_cpa - t_det``: the time left to react after the first possible fix.
* needed lateral displacement ``delta = c - m0`` (``> 0`` on a collision course), and the shortest
  time in which the airframe can achieve it, a physical bound (any path follower):
  - ``paper`` kinematics (velocity jumps to any ``|v| <= max_speed``):
    ``tau_min = delta / sqrt(max_speed^2 - v^2)``, ``v`` the leader's speed;
  - ``fixedwing`` (eq. 1-9 envelope): ``tau_min = sqrt(2 delta / a_lat)``,
    ``a_lat = g sqrt(n_max^2 - 1)`` (the load-factor limit, every bank allowed).
* unavoidable: on a collision course and (never detected before ``t_cpa`` or ``tau < tau_min``).
* avoidable: ``tau >= tau_safe = avoidance.horizon_s + sensing.period_s + 2 dt_s + T_dyn`` with
  ``T_dyn`` = :data:`FIXEDWING_LAG_S` for fixed-wing dynamics (bank roll-in and velocity loop), 0
  for the kinematic model: the predictive trigger looks ``horizon_s`` ahead, one sensing period
  may pass before a better fix, one cycle before the command acts. A UAV that is clear or whose
  collision course is avoidable counts as avoidable.
* otherwise uncertain (the band above): the generator draws again.

The verdict of an obstacle is the worst over the UAVs (unavoidable > uncertain > avoidable > clear).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from companion.constants import GRAVITY_MPS2
from companion.envelope import load_envelope
from companion.fusion.vft import uniform_angles
from companion.isac.dmrs import DmrsConfig
from companion.isac.snr import snr_model
from companion.scenario import ObstacleSpec, Scenario
from sitl.scene import REGION_MARGIN

#: Miss distance beyond the collision distance at which an obstacle is harmless on the nominal path, m.
CLEAR_MARGIN_M: float = 3.0
#: Fewest reports with which the MUAV can fuse a FIRST fix, without a prior (TWLS, companion.fusion.twls;
#: with a track as prior 4 suffice, which does not help to start one).
MIN_REPORTS: int = 5
#: SNR margin above the detection threshold for a report to count as certain, dB.
DETECT_MARGIN_DB: float = 3.0
#: Extra reaction time of the fixed-wing dynamics (roll-in, velocity loop), s.
FIXEDWING_LAG_S: float = 2.0
#: Time grid of the nominal flight, s.
GRID_S: float = 0.1

VERDICTS = ("clear", "avoidable", "uncertain", "unavoidable")


@dataclass(frozen=True)
class ObstacleRisk:
    """Verdict of one obstacle (module docstring). Times in s, distances in m."""

    name: str
    verdict: str                 #: one of VERDICTS
    uav_id: int                  #: the UAV that decided the verdict (-1: none)
    miss_m: float                #: its nominal miss distance m0
    collision_distance_m: float  #: c
    cpa_time_s: float            #: t_cpa
    detect_time_s: float         #: t_det (nan: never before t_cpa)
    tau_s: float                 #: t_cpa - t_det (nan: never detected)
    tau_min_s: float             #: physical bound on the time needed
    tau_safe_s: float
    reason: str


@dataclass(frozen=True)
class NominalFlight:
    """The nominal flight of a scenario on a ``GRID_S`` grid: ``time_s [T]``, ``vft_enu_m [T, P, 3]``,
    ``vft_vel_enu_mps [T, P, 3]`` (finite differences), leader speed ``[T]`` (m/s)."""

    time_s: np.ndarray
    vft_enu_m: np.ndarray
    vft_vel_enu_mps: np.ndarray
    leader_speed_mps: np.ndarray


def nominal_flight(scn: Scenario, leader_path=None) -> NominalFlight:
    """Every UAV on its uniform VFT (eq. 10-12, ``scn.orientation``, altitude offsets) over the mission
    (vectorised form of :func:`companion.fusion.vft.formation_targets`)."""
    path = leader_path if leader_path is not None else scn.leader.path(scn.duration_s + 1.0, GRID_S)
    n = int(round(scn.duration_s / GRID_S)) + 1
    t = np.arange(n) * GRID_S
    if abs(path.dt_s - GRID_S) < 1e-12 and path.pos_enu_m.shape[0] >= n:
        p, v = path.pos_enu_m[:n], path.vel_enu_mps[:n]
    else:
        p = np.array([path.position(tk) for tk in t])
        v = np.array([path.velocity(tk) for tk in t])
    th0 = np.arctan2(v[:, 1], v[:, 0]) if scn.orientation == "heading" else np.arctan2(p[:, 1], p[:, 0])
    th = th0[:, None] + uniform_angles(len(scn.uavs))[None, :]
    off = np.asarray(scn.altitude_offsets_m if scn.altitude_offsets_m else [0.0] * len(scn.uavs))
    vft = np.empty((n, len(scn.uavs), 3))
    vft[:, :, 0] = p[:, None, 0] + scn.radius_m * np.cos(th)
    vft[:, :, 1] = p[:, None, 1] + scn.radius_m * np.sin(th)
    vft[:, :, 2] = p[:, None, 2] + off[None, :]
    vel = np.gradient(vft, GRID_S, axis=0)
    return NominalFlight(t, vft, vel, np.linalg.norm(v, axis=1))


@lru_cache(maxsize=1)
def _sensing_limits() -> tuple[DmrsConfig, float, float, float]:
    """Table 1 DM-RS configuration, its usable range (m) and range rate (m/s) (REGION_MARGIN of the
    unambiguous region) and the airframe's lateral acceleration bound (m/s^2); computed once."""
    cfg = DmrsConfig.paper_table1()
    n = load_envelope().max_load_factor
    return (cfg, cfg.max_range_m * REGION_MARGIN, cfg.max_range_rate_mps * REGION_MARGIN,
            GRAVITY_MPS2 * math.sqrt(max(n * n - 1.0, 1e-6)))


def _snr_model(scn: Scenario):
    """The scenario's SNR model (:func:`companion.isac.snr.snr_model`)."""
    return snr_model(scn.sensing, DmrsConfig.paper_table1())


def detect_time(scn: Scenario, flight: NominalFlight, obstacle: ObstacleSpec, until_s: float) -> float:
    """First sensing instant in ``[appear_s, until_s)`` at which ``MIN_REPORTS`` UAVs can report
    ``obstacle`` (module docstring), s; ``nan`` if none."""
    _, r_hi, v_hi, _ = _sensing_limits()
    per = scn.sensing.period_s
    sm = _snr_model(scn)
    k0 = math.ceil(obstacle.appear_s / per - 1e-9)
    t_end = min(until_s, obstacle.disappear_s, scn.duration_s)
    k = k0
    while k * per < t_end - 1e-9:
        tk = k * per
        j = min(int(round(tk / GRID_S)), flight.time_s.size - 1)
        d = obstacle.position_at(tk)[None, :] - flight.vft_enu_m[j]
        rng = np.linalg.norm(d, axis=1)
        rate = np.einsum("pi,pi->p", d, np.asarray(obstacle.velocity_enu_mps)[None, :] - flight.vft_vel_enu_mps[j])
        rate = rate / np.maximum(rng, 1e-9)
        ok = (rng < r_hi) & (np.abs(rate) < v_hi) & (sm.snr_db(np.maximum(rng, 1.0)) >= scn.sensing.min_snr_db + DETECT_MARGIN_DB)
        if int(ok.sum()) >= MIN_REPORTS:
            return tk
        k += 1
    return float("nan")


def tau_min_s(scn: Scenario, delta_m: float, speed_mps: float) -> float:
    """Physical lower bound on the time to displace a UAV laterally by ``delta_m`` (module docstring), s."""
    if delta_m <= 0.0:
        return 0.0
    if scn.follower.dynamics == "paper":
        v_lat = math.sqrt(max(scn.max_speed_mps ** 2 - speed_mps ** 2, 1e-6))
        return delta_m / v_lat
    return math.sqrt(2.0 * delta_m / _sensing_limits()[3])


def tau_safe_s(scn: Scenario) -> float:
    """Reaction time after the first fix that the pipeline's avoidance surely needs no more than, s."""
    lag = FIXEDWING_LAG_S if scn.follower.dynamics == "fixedwing" else 0.0
    return scn.avoidance.horizon_s + scn.sensing.period_s + 2.0 * scn.dt_s + lag


def assess_obstacle(scn: Scenario, flight: NominalFlight, index: int) -> ObstacleRisk:
    """Verdict for ``scn.obstacles[index]`` (module docstring)."""
    o = scn.obstacles[index]
    t = flight.time_s
    present = (t >= o.appear_s) & (t < o.disappear_s)
    if not np.any(present):
        return ObstacleRisk(o.name, "clear", -1, math.inf, math.nan, math.nan, math.nan, math.nan, 0.0,
                            tau_safe_s(scn), "never present during the mission")
    tp = t[present]
    d = np.linalg.norm(o.position_at(tp)[:, None, :] - flight.vft_enu_m[present], axis=2)      # [T', P]
    rank = {"clear": 0, "avoidable": 1, "uncertain": 2, "unavoidable": 3}
    worst: ObstacleRisk | None = None
    safe = tau_safe_s(scn)
    for i, u in enumerate(scn.uavs):
        j = int(np.argmin(d[:, i]))
        m0, t_cpa = float(d[j, i]), float(tp[j])
        c = o.radius_m + u.half_span_m
        if m0 >= c + CLEAR_MARGIN_M:
            r = ObstacleRisk(o.name, "clear", u.uav_id, m0, c, t_cpa, math.nan, math.nan, 0.0, safe,
                             f"nominal miss {m0:.1f} m >= c + {CLEAR_MARGIN_M:g} m")
        else:
            td = detect_time(scn, flight, o, t_cpa)
            tau = t_cpa - td if np.isfinite(td) else math.nan
            tmin = tau_min_s(scn, c - m0, float(flight.leader_speed_mps[min(int(round(t_cpa / GRID_S)), t.size - 1)]))
            if m0 < c and (not np.isfinite(tau) or tau < tmin):
                why = (f"no fix before the closest approach (fewer than {MIN_REPORTS} UAVs can report it)" if not np.isfinite(tau)
                       else f"first fix {tau:.2f} s before the closest approach < {tmin:.2f} s needed")
                r = ObstacleRisk(o.name, "unavoidable", u.uav_id, m0, c, t_cpa, td, tau, tmin, safe, why)
            elif np.isfinite(tau) and tau >= safe:
                r = ObstacleRisk(o.name, "avoidable", u.uav_id, m0, c, t_cpa, td, tau, tmin, safe,
                                 f"first fix {tau:.2f} s before the closest approach >= {safe:.2f} s")
            else:
                r = ObstacleRisk(o.name, "uncertain", u.uav_id, m0, c, t_cpa, td, tau, tmin, safe,
                                 "between the physical bound and the avoidance's reaction time")
        if worst is None or rank[r.verdict] > rank[worst.verdict] or (
                r.verdict == worst.verdict and r.miss_m < worst.miss_m):
            worst = r
    return worst
