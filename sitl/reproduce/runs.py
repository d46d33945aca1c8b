"""The missions of the reproduction: single runs of every variant and the seeded Monte Carlo sets.

All missions run in the in-process runner (:func:`sitl.mission.runner.run_mission`, unchanged),
``jobs`` at a time in worker processes (each mission is one seeded generator, so the result does
not depend on ``jobs``). Names:

* avoidance scenario (``paper.toml``): ``VF``, ``FF`` (VFEO off), ``no-avoid`` (avoidance and VFEO off);
* sensing scenario (``paper_vfeo.toml``), prefixed :data:`SENSE`: ``VF``, ``FF``, ``VF-radar``,
  ``FF-radar``, ``VF-always``, ``VF-planar``, ``FF-planar``, ``VF-conf90``;
* VFEO-during-avoidance scenario (``paper_vfeo_avoid.toml``), prefixed :data:`VAVOID`: ``VF``, ``FF``, ``no-avoid``.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm import tqdm

from companion.pipeline.followers import make_follower
from sitl.mission import metrics as M
from sitl.mission.runner import DeadbeatFollower, run_mission

log = logging.getLogger("skyweave.reproduce")

#: Prefix of the runs of the sensing (VFEO) scenario.
SENSE = "S-"
#: Prefix of the runs of the VFEO-during-avoidance scenario.
VAVOID = "A-"
#: Variants of the avoidance scenario the table and the figures need.
AVOID_VARIANTS = ("VF", "FF", "no-avoid")


def variants(scn) -> dict:
    """name -> scenario of every variant of ``scn`` the figures and the table use."""
    ff = replace(scn.vfeo, enabled=False)
    radar = replace(scn.sensing, snr_model="radar")
    planar = tuple(0.0 for _ in scn.uavs)
    return {"VF": scn, "FF": scn.replace(vfeo=ff),
            "no-avoid": scn.replace(avoidance=replace(scn.avoidance, enabled=False), vfeo=ff),
            "VF-radar": scn.replace(sensing=radar), "FF-radar": scn.replace(sensing=radar, vfeo=ff),
            "VF-always": scn.replace(vfeo=replace(scn.vfeo, gating="always")),
            "VF-planar": scn.replace(altitude_offsets_m=planar),
            "FF-planar": scn.replace(altitude_offsets_m=planar, vfeo=ff),
            "VF-conf90": scn.replace(vfeo=replace(scn.vfeo, confidence=0.9))}


SENSE_VARIANTS = ("VF", "FF", "VF-radar", "FF-radar", "VF-always", "VF-planar", "FF-planar", "VF-conf90")


def mission_set(avoid_scn, sensing_scn=None, vavoid_scn=None) -> dict:
    """name -> scenario of every single run (see the module docstring for the names)."""
    out = {k: v for k, v in variants(avoid_scn).items() if k in AVOID_VARIANTS}
    if sensing_scn is not None:
        out.update({SENSE + k: v for k, v in variants(sensing_scn).items() if k in SENSE_VARIANTS})
    if vavoid_scn is not None:
        out.update({VAVOID + k: v for k, v in variants(vavoid_scn).items() if k in AVOID_VARIANTS})
    return out


def fly(scn):
    """One mission with the scenario's follower (the analytic deadbeat follower if the policy is
    unusable, logged): the record, picklable for the worker pool."""
    try:
        follower = make_follower(scn)
    except ValueError as exc:
        log.warning("no usable AWPF policy (%s); flying the analytic deadbeat follower", exc)
        follower = DeadbeatFollower(scn.dt_s)
    return run_mission(scn, follower=follower)


def default_jobs() -> int:
    """Worker processes: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def run_all(named: dict, jobs: int = 1, desc: str = "missions", progress: bool = True) -> dict:
    """name -> record of every scenario of ``named``, ``jobs`` processes at a time (1: in this process)."""
    names = list(named)
    if jobs <= 1 or len(names) <= 1:
        it = tqdm(names, desc=desc, unit="mission", disable=not progress)
        return {k: fly(named[k]) for k in it}
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
        futs = {k: ex.submit(fly, named[k]) for k in names}
        return {k: futs[k].result() for k in tqdm(names, desc=desc, unit="mission", disable=not progress)}


@dataclass
class VfeoMonteCarlo:
    """FF vs VF at every VFEO event of the VF runs over ``seeds`` (one SNR model).

    Per event ``e`` (VFEO ran at cycle k of seed s): ``vf_err_m[e]`` / ``ff_err_m[e]`` = |s_hat - s| at
    k+1 of the VF run and of the FF run of the same seed (the same echo noise up to k: the runs share
    the seeded generator until VFEO moves the formation), ``p_below[e]`` = the CRLB-expected probability of
    an error below zeta at k+1, ``time_s[e]``, ``seed[e]``. Per seed: RMS error over ``window_s``."""

    snr: str
    seeds: tuple
    zeta_m: float
    time_s: list = field(default_factory=list)
    seed: list = field(default_factory=list)
    vf_err_m: list = field(default_factory=list)
    ff_err_m: list = field(default_factory=list)
    p_below: list = field(default_factory=list)
    vf_rms_m: list = field(default_factory=list)
    ff_rms_m: list = field(default_factory=list)
    nees: list = field(default_factory=list)

    @property
    def events(self) -> int:
        return len(self.vf_err_m)


def _window_rms(rec, obstacle: int, window_s) -> float:
    t = rec["time_s"]
    sl = (t >= window_s[0]) & (t < window_s[1])
    e = M.obstacle_errors(rec)[sl, obstacle]
    return float(np.sqrt(np.nanmean(e**2))) if np.isfinite(e).any() else float("nan")


def vfeo_monte_carlo(scn, seeds, jobs: int = 1, snr: str = "20 dB", window_s=(260.0, 300.0),
                     obstacle: int = 1, duration_s: float | None = 300.0, progress: bool = True) -> VfeoMonteCarlo:
    """Paired FF / VF runs of ``scn`` (``snr`` "20 dB": the scenario's; "radar": the radar equation) per
    seed, cut at ``duration_s`` (None: the whole mission; the events of the sensing scenario are at
    270-310 s); VFEO events are the VF run's triggered cycles with ``t >= window_s[0]``."""
    base = scn if snr != "radar" else scn.replace(sensing=replace(scn.sensing, snr_model="radar"))
    if duration_s is not None:
        base = base.replace(duration_s=float(min(duration_s, base.duration_s)))
    ff = replace(base.vfeo, enabled=False)
    named = {}
    for s in seeds:
        named[("VF", int(s))] = base.replace(seed=int(s))
        named[("FF", int(s))] = base.replace(seed=int(s), vfeo=ff)
    recs = run_all(named, jobs, desc=f"VFEO Monte Carlo ({snr})", progress=progress)
    out = VfeoMonteCarlo(snr, tuple(int(s) for s in seeds), float(base.zeta_m))
    for s in out.seeds:
        vf, fx = recs[("VF", s)], recs[("FF", s)]
        t = vf["time_s"]
        ev = np.flatnonzero(vf["vfeo_triggered"][:-1] & (t[:-1] >= window_s[0]))
        ev_vf = M.obstacle_errors(vf)[ev + 1, obstacle]
        ev_ff = M.obstacle_errors(fx)[ev + 1, obstacle]
        pb = {x.time_s: x.p_below_zeta for x in M.vfeo_events(vf) if x.triggered}
        for k, a, b in zip(ev, ev_vf, ev_ff):
            out.time_s.append(float(t[k]))
            out.seed.append(s)
            out.vf_err_m.append(float(a))
            out.ff_err_m.append(float(b))
            out.p_below.append(float(pb.get(float(t[k]), float("nan"))))
        out.vf_rms_m.append(_window_rms(vf, obstacle, window_s))
        out.ff_rms_m.append(_window_rms(fx, obstacle, window_s))
        out.nees += list(M.nees(vf, obstacle, (int(window_s[0]), int(window_s[1]))))
    return out


@dataclass
class AvoidanceMonteCarlo:
    """Avoidance metrics of one scenario variant over seeds (one entry per seed; NaN: no episode)."""

    name: str
    seeds: tuple
    following_error_m: list = field(default_factory=list)   #: mean, following phase, outside avoidance/VFEO
    chase_end_s: list = field(default_factory=list)
    first_trigger_s: list = field(default_factory=list)     #: first avoidance start (chasing phase)
    follow_start_s: list = field(default_factory=list)      #: first avoidance start in the following phase
    follow_end_s: list = field(default_factory=list)        #: last avoidance end in the following phase
    max_error_avoid_m: list = field(default_factory=list)   #: max following error during following-phase avoidance
    min_dist_m: list = field(default_factory=list)          #: [O] min distance obstacle -> any UAV
    collision: list = field(default_factory=list)
    vfeo_during_avoid: list = field(default_factory=list)   #: VFEO cycles while avoidance was active
    obstacle_rms_avoid_m: list = field(default_factory=list)  #: RMS obstacle error during following-phase avoidance


def avoidance_summary(rec, follow_after_s: float = 50.0) -> dict:
    """The per-mission avoidance metrics of :class:`AvoidanceMonteCarlo` (one record)."""
    S = M.summarize(rec)
    ep = list(S.episodes)
    ch = [x for x in ep if x.start_s < follow_after_s]
    fo = [x for x in ep if x.start_s >= follow_after_s]
    act = rec["avoid_active"].any(axis=1)
    trig = rec["vfeo_triggered"][:-1]
    t = rec["time_s"][:-1]
    o = 1 if rec["est_pos_enu_m"].shape[1] > 1 else 0     # s1: the obstacle of the following phase
    if fo:
        sl = (t >= fo[0].start_s) & (t < fo[-1].end_s)
        e = M.obstacle_errors(rec)[:-1][sl, o]
        rms = float(np.sqrt(np.nanmean(e**2))) if np.isfinite(e).any() else float("nan")
    else:
        rms = float("nan")
    return {"following_error_m": S.following_error_mean_m, "chase_end_s": S.following_start_s,
            "first_trigger_s": ch[0].start_s if ch else float("nan"),
            "follow_start_s": fo[0].start_s if fo else float("nan"),
            "follow_end_s": fo[-1].end_s if fo else float("nan"),
            "max_error_avoid_m": max(x.max_error_m for x in fo) if fo else float("nan"),
            "min_dist_m": S.min_obstacle_distance_m.min(axis=1).tolist(), "collision": bool(S.collision),
            "vfeo_during_avoid": int(np.sum(trig & act & (t >= follow_after_s))), "obstacle_rms_avoid_m": rms}


def avoidance_monte_carlo(scn, seeds, jobs: int = 1, with_ff: bool = False,
                          progress: bool = True) -> dict[str, AvoidanceMonteCarlo]:
    """``{"VF": ..., ["FF": ...]}`` avoidance metrics of ``scn`` over ``seeds`` (FF: VFEO off, same seeds)."""
    names = {"VF": scn}
    if with_ff:
        names["FF"] = scn.replace(vfeo=replace(scn.vfeo, enabled=False))
    named = {(n, int(s)): v.replace(seed=int(s)) for n, v in names.items() for s in seeds}
    recs = run_all(named, jobs, desc=f"avoidance Monte Carlo ({scn.name})", progress=progress)
    out = {}
    for n in names:
        mc = AvoidanceMonteCarlo(f"{scn.name} {n}", tuple(int(s) for s in seeds))
        for s in mc.seeds:
            for k, v in avoidance_summary(recs[(n, s)]).items():
                getattr(mc, k).append(v)
        out[n] = mc
    return out
