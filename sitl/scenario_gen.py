"""Seeded random mission scenarios for the randomised test tier (issue 11 item 5). Pure: no I/O.

``generate(seed, options)`` returns a :class:`GeneratedScenario`: a validated
:class:`companion.scenario.Scenario` plus the generator's own prediction, per obstacle, of
whether a collision is unavoidable (:mod:`sitl.scenario_risk`; the rule is stated there).
:func:`sitl.scenario_toml.scenario_to_toml` writes it as a file that ``load_scenario`` reads back
equal (the multi-process mission takes a file).

Why our own seeded generator and not ``hypothesis``: the tier must be reproducible from one
integer - a failing seed is pasted into a regression list and must give the same scenario in a
year, on any machine, whatever else the test run did. ``hypothesis`` derives examples from its
own engine state, database and version (a shrunk example is not a stable id), and its strength,
shrinking, needs cheap runs, while one mission costs a second and the interesting failures are
in the mission rather than in the input's size. ``numpy.random.default_rng(seed)`` (PCG64) with a
fixed draw order gives exactly that, needs no new dependency, and keeps the draws in one module.
(The draw order is part of the format: changing it changes every seed's scenario; the unit tests
pin a few seeds' fingerprints so that such a change is noticed.)

What is drawn (``GenOptions``; defaults cover issue 11's ranges):

* 3 to 12 UAVs on a circle of 15-35 m (``r_min`` 5 m kept, eq. 15), orientation ``heading``,
  altitude offsets of +-1 to 3 m (a coplanar formation cannot resolve the obstacle's mirror);
  each UAV starts on its VFT (+- 2 m) with the leader's velocity;
* leader at 20-40 m/s: ``fixedwing`` dynamics (eq. 1-9 envelope) when the speed is within
  23.5-30 m/s (half of those) or always with ``jsbsim=True`` (the JSBSim mesh mission), else
  the ``paper`` kinematics; 2-4 segments after a straight start of 8-15 s: straight, turns
  (fixed-wing: within the bank and airspeed envelope of every slot), climbs and climbing turns;
* sensing: fixed SNR (10-25 dB) or the radar equation with RCS 0.01-1 m^2 (log-uniform);
* 0 to 3 obstacles of the :data:`KINDS`, aimed (all but ``receding``) at a random UAV's VFT with a
  miss below 40 % of the collision distance: ``head-on`` (opposite, 3-15 m/s), ``crossing``
  (perpendicular, 5-20 m/s), ``overtaking`` (from behind, 5-15 m/s faster than the formation, or
  a slow obstacle ahead that the formation overtakes), ``static-on-track`` (at rest on the VFT
  track), ``receding`` (behind and to the side, slower than the formation: its range crosses the
  unambiguous range during the mission - the issue-11 stall), ``pop-up`` (appears 40-100 m from
  the nearest UAV on a collision course);
* path follower: the analytic deadbeat law (70 %) or the shipped AWPF policy; VFEO on (80 %).

An obstacle whose verdict is ``uncertain`` is drawn again (up to :data:`MAX_TRIES` times, then
left out and counted in ``GeneratedScenario.dropped``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.failsafe import FailsafeSpec
from companion.fusion.vft import formation_targets
from companion.scenario import (AvoidanceSpec, FollowerSpec, LeaderSegment, LeaderSpec, ObstacleSpec, Scenario,
                                SensingSpec, UavSpec, VfeoSpec, validate)
from sitl.scenario_risk import ObstacleRisk, assess_obstacle, nominal_flight

KINDS = ("head-on", "crossing", "overtaking", "static-on-track", "receding", "pop-up")
#: Draws per obstacle before an uncertain one is left out.
MAX_TRIES: int = 12
#: Fixed-wing: leader speed band (every slot inside the 21.4-34.7 m/s envelope in turns), m/s.
FW_SPEED_MPS = (23.5, 30.0)
FW_MAX_BANK_RAD = math.radians(25.0)
FW_MAX_CLIMB_MPS = 1.5
PAPER_MAX_TURN_DEG_S = 6.0
PAPER_MAX_CLIMB_MPS = 3.0
#: DM-RS unambiguous range of Table 1 (companion.isac.dmrs.DmrsConfig.max_range_m), m.
UNAMBIGUOUS_RANGE_M = 624.568
#: A receding obstacle ends at least this far beyond the unambiguous range, m.
RECEDE_MARGIN_M = 25.0


@dataclass(frozen=True)
class GenOptions:
    """What :func:`generate` may draw (defaults: issue 11 item 5)."""

    min_uavs: int = 3
    max_uavs: int = 12
    min_obstacles: int = 0
    max_obstacles: int = 3
    duration_s: tuple[float, float] = (25.0, 45.0)
    dt_s: float = 0.5
    speed_mps: tuple[float, float] = (20.0, 40.0)
    #: JSBSim-flyable (the multi-process mission): fixed-wing dynamics, speeds within FW_SPEED_MPS
    jsbsim: bool = False
    kinds: tuple[str, ...] = KINDS

    def __post_init__(self) -> None:
        if not 1 <= self.min_uavs <= self.max_uavs:
            raise ValueError("GenOptions: need 1 <= min_uavs <= max_uavs")
        if not 0 <= self.min_obstacles <= self.max_obstacles:
            raise ValueError("GenOptions: need 0 <= min_obstacles <= max_obstacles")
        bad = set(self.kinds) - set(KINDS)
        if bad or not self.kinds:
            raise ValueError(f"GenOptions.kinds must be a non-empty subset of {KINDS}, got {self.kinds}")
        if not 0 < self.duration_s[0] <= self.duration_s[1]:
            raise ValueError("GenOptions.duration_s must be (lo, hi) with 0 < lo <= hi")


@dataclass(frozen=True)
class GeneratedScenario:
    """A generated scenario, its obstacles' kinds and the generator's collision prediction."""

    seed: int
    scenario: Scenario
    kinds: tuple[str, ...]                   #: per obstacle (scenario order)
    risks: tuple[ObstacleRisk, ...]          #: per obstacle
    dropped: int = 0                         #: obstacles left out (uncertain after MAX_TRIES)

    @property
    def unavoidable(self) -> tuple[str, ...]:
        """Names of the obstacles with which a collision is allowed (predicted unavoidable)."""
        return tuple(r.name for r in self.risks if r.verdict == "unavoidable")

    @property
    def collision_unavoidable(self) -> bool:
        return bool(self.unavoidable)


# =========================================================================== draws
def _r(x: float, nd: int = 3) -> float:
    return float(round(float(x), nd))


def _leader(rng: np.random.Generator, fixedwing: bool, speed: float, radius: float, duration: float) -> LeaderSpec:
    """Start, track and 2-4 segments after a straight start (module docstring)."""
    if fixedwing:
        w_max = min(3.0, math.degrees((speed - 22.5) / radius), math.degrees((33.0 - speed) / radius),
                    math.degrees(9.80665 * math.tan(FW_MAX_BANK_RAD) / speed))
        c_max = FW_MAX_CLIMB_MPS
    else:
        w_max, c_max = PAPER_MAX_TURN_DEG_S, PAPER_MAX_CLIMB_MPS
    segs = [LeaderSegment(duration_s=_r(rng.uniform(8.0, 15.0), 1), speed_mps=speed)]
    for _ in range(int(rng.integers(1, 4))):
        shape = rng.choice(["straight", "turn", "climb", "climbing-turn"])
        w = 0.0 if shape in ("straight", "climb") else _r(rng.uniform(0.3, 1.0) * w_max * rng.choice([-1, 1]), 1)
        c = 0.0 if shape in ("straight", "turn") else _r(rng.uniform(0.3, 1.0) * c_max * rng.choice([-1, 1]), 2)
        segs.append(LeaderSegment(duration_s=_r(rng.uniform(8.0, 25.0), 1), speed_mps=speed,
                                  turn_rate_rad_s=math.radians(w), climb_rate_mps=c))
    track_deg = float(rng.integers(0, 360))
    start = (_r(rng.uniform(-500, 500), 1), _r(rng.uniform(-500, 500), 1), _r(rng.uniform(120.0, 200.0), 1))
    desc = ", ".join(f"{g.duration_s:g} s {math.degrees(g.turn_rate_rad_s):+.1f} deg/s {g.climb_rate_mps:+.2f} m/s"
                     for g in segs)
    return LeaderSpec(start_enu_m=start, track_rad=math.radians(track_deg), segments=tuple(segs),
                      description=f"{speed:g} m/s: {desc}")


def _unit_perp(rng: np.random.Generator, w: np.ndarray) -> np.ndarray:
    """A random unit vector perpendicular to ``w`` ([3])."""
    a = rng.normal(size=3)
    n = np.linalg.norm(w)
    if n > 1e-9:
        a = a - np.dot(a, w) / n ** 2 * w
    return a / max(np.linalg.norm(a), 1e-12)


def _obstacle(rng: np.random.Generator, scn: Scenario, flight, kind: str, name: str) -> ObstacleSpec:
    """One obstacle of ``kind`` (module docstring) against the nominal flight."""
    T = scn.duration_s
    radius = _r(rng.uniform(0.3, 1.5), 2)
    path_t = flight.time_s
    assert abs(path_t[-1] - T) < 1e-9
    if kind == "receding":
        lp = scn.leader.path(1.0)
        v0 = lp.velocity(0.0)
        h = v0 / max(np.linalg.norm(v0), 1e-9)
        side = np.array([-h[1], h[0], 0.0]) * rng.choice([-1, 1])
        r0 = rng.uniform(300.0, 520.0)
        pos = lp.position(0.0) - r0 * h + side * rng.uniform(scn.radius_m + 15.0, scn.radius_m + 45.0)
        pos[2] += rng.uniform(-5.0, 5.0)
        lo_mps = max(3.0, (650.0 - r0) / max(T - 5.0, 1.0))
        recede = rng.uniform(lo_mps, max(lo_mps, 20.0))
        # faster until the range at the end exceeds the unambiguous range by RECEDE_MARGIN_M (turns shorten it)
        while True:
            vel = (np.linalg.norm(v0) - recede) * h
            end = np.linalg.norm(pos + vel * T - flight.vft_enu_m[-1], axis=1).min()
            if end > UNAMBIGUOUS_RANGE_M + RECEDE_MARGIN_M or recede > 80.0:
                break
            recede += 2.0
        return ObstacleSpec(name, tuple(_r(x) for x in pos), tuple(_r(x) for x in vel), 0.0, math.inf, radius)
    # aimed at a UAV's VFT at t_cpa with a small miss
    i = int(rng.integers(0, len(scn.uavs)))
    lo = min(12.0 if kind != "pop-up" else 6.0, T - 3.0)
    t_cpa = _r(rng.uniform(lo, max(lo, T - 3.0)), 1)
    k = int(round(t_cpa / (path_t[1] - path_t[0])))
    x_hit = flight.vft_enu_m[k, i]
    v_u = flight.vft_vel_enu_mps[k, i]
    speed = float(np.linalg.norm(v_u))
    h = v_u / max(speed, 1e-9)
    hh = np.array([h[0], h[1], 0.0]) / max(math.hypot(h[0], h[1]), 1e-9)
    perp = np.array([-hh[1], hh[0], 0.0]) * rng.choice([-1, 1])
    if kind == "head-on":
        vel = -rng.uniform(3.0, 15.0) * hh
    elif kind == "crossing":
        vel = rng.uniform(5.0, 20.0) * perp + np.array([0.0, 0.0, rng.uniform(-2.0, 2.0)])
    elif kind == "overtaking":
        vel = (speed + rng.uniform(5.0, 15.0)) * hh if rng.random() < 0.5 else rng.uniform(0.2, 0.6) * speed * hh
    elif kind == "static-on-track":
        vel = np.zeros(3)
    else:   # pop-up: any direction, on a collision course
        vel = rng.uniform(0.0, 15.0) * _unit_perp(rng, rng.normal(size=3))
    vel = np.array([_r(x) for x in vel])
    w = vel - v_u                                        # obstacle relative to the UAV
    c = radius + scn.uavs[i].half_span_m
    x_obs = x_hit + _unit_perp(rng, w) * rng.uniform(0.0, 0.4 * c)
    closing = max(float(np.linalg.norm(w)), 1e-3)
    if kind == "pop-up":
        appear = t_cpa - rng.uniform(40.0, 100.0) / closing
    else:
        appear = t_cpa - rng.uniform(200.0, 550.0) / closing
    appear = max(_r(appear, 1), 0.0)
    pos = x_obs - vel * (t_cpa - appear)
    disappear = math.inf if rng.random() < 0.7 else _r(min(t_cpa + rng.uniform(3.0, 12.0), T + 5.0), 1)
    return ObstacleSpec(name, tuple(_r(x) for x in pos), tuple(float(x) for x in vel), appear, disappear, radius)


def generate(seed: int, options: GenOptions = GenOptions()) -> GeneratedScenario:
    """A valid scenario drawn from ``seed`` (module docstring); same seed and options, same scenario."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng([int(seed), 0x5CE9])
    op = options
    P = int(rng.integers(op.min_uavs, op.max_uavs + 1))
    duration = float(int(rng.uniform(*op.duration_s)))
    speed = _r(rng.uniform(*op.speed_mps), 1)
    fw_ok = FW_SPEED_MPS[0] <= speed <= FW_SPEED_MPS[1]
    if op.jsbsim:
        speed = _r(rng.uniform(*FW_SPEED_MPS), 1)
        fixedwing = True
    else:
        fixedwing = fw_ok and rng.random() < 0.5
    r_min = 5.0
    radius = _r(max(rng.uniform(15.0, 35.0), 1.2 * r_min / (2.0 * math.sin(math.pi / P)) if P > 1 else 0.0), 1)
    leader = _leader(rng, fixedwing, speed, radius, duration)
    off_mag = _r(rng.uniform(1.0, 3.0), 2)
    offsets = tuple(0.0 if j == 0 else (off_mag if j % 2 else -off_mag) for j in range(P))
    ids = tuple(range(1, P + 1))
    path = leader.path(duration + 1.0, 0.1)
    ft = formation_targets(0.0, ids, path.position(0.0), path.velocity(0.0), radius, orientation="heading")
    v0 = tuple(_r(x) for x in path.velocity(0.0))
    uavs = tuple(UavSpec(uav_id=u, start_enu_m=tuple(_r(ft.targets_enu_m[j, a] + (offsets[j] if a == 2 else 0.0)
                                                         + rng.uniform(-2.0, 2.0)) for a in range(3)),
                         start_vel_enu_mps=v0) for j, u in enumerate(ids))
    if rng.random() < 0.5:
        sensing = SensingSpec(snr_model="fixed", snr_db=_r(rng.uniform(10.0, 25.0), 1))
    else:
        sensing = SensingSpec(snr_model="radar", rcs_m2=float(f"{10 ** rng.uniform(-2.0, 0.0):.4g}"))
    if rng.random() < 0.7:
        follower = FollowerSpec(kind="deadbeat", dynamics="fixedwing" if fixedwing else "paper")
    elif fixedwing:
        follower = FollowerSpec(kind="policy", policy_name="fixedwing", track_frame=False, dynamics="fixedwing")
    else:
        follower = FollowerSpec(kind="policy", policy_name="paper", dynamics="paper", speed_frame_mps=16.0)
    vfeo = VfeoSpec(enabled=bool(rng.random() < 0.8))
    muav = int(ids[int(rng.integers(0, P))])
    base = Scenario(name=f"gen-{seed}", duration_s=duration, dt_s=op.dt_s, seed=int(seed), radius_m=radius,
                    r_min_m=r_min, r_s_m=5.0, zeta_m=_r(rng.uniform(0.5, 2.0), 2),
                    max_speed_mps=34.0 if fixedwing else 78.0, muav_id=muav, orientation="heading", uavs=uavs,
                    leader=leader, sensing=sensing, avoidance=AvoidanceSpec(), vfeo=vfeo, follower=follower,
                    altitude_offsets_m=offsets, failsafe=FailsafeSpec())
    flight = nominal_flight(base, path)
    n_obs = int(rng.integers(op.min_obstacles, op.max_obstacles + 1))
    obstacles: list[ObstacleSpec] = []
    kinds: list[str] = []
    risks: list[ObstacleRisk] = []
    dropped = 0
    for j in range(n_obs):
        kind = str(rng.choice(list(op.kinds)))
        for _ in range(MAX_TRIES):
            o = _obstacle(rng, base, flight, kind, f"o{j}-{kind}")
            trial = replace(base, obstacles=(o,))
            risk = assess_obstacle(trial, flight, 0)
            if risk.verdict != "uncertain":
                obstacles.append(o)
                kinds.append(kind)
                risks.append(risk)
                break
        else:
            dropped += 1
    unav = [r.name for r in risks if r.verdict == "unavoidable"]
    desc = (f"generated (sitl.scenario_gen) seed {seed}: {P} UAVs, {speed:g} m/s, "
            f"{'fixedwing' if fixedwing else 'paper'} dynamics, {follower.kind}, "
            f"{sensing.snr_model} SNR, obstacles [{', '.join(kinds)}]; "
            f"predicted unavoidable: [{', '.join(unav)}]")
    scn = replace(base, obstacles=tuple(obstacles), description=desc)
    validate(scn)
    return GeneratedScenario(int(seed), scn, tuple(kinds), tuple(risks), dropped)
