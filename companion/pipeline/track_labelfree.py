"""Stage 2, label-free (issue 14): unlabelled detection lists of the formation -> obstacle tracks.

Selected by ``[sensing] labels = "label-free"`` (default ``"truth-index"``:
:mod:`companion.pipeline.track`). Pure; the MUAV process can call :func:`track_labelfree` on the
:class:`~companion.tracking.records.DetectionList` records it receives over the mesh, and the
in-process runner calls the very same function. One pure function per step:

1. companion side, :func:`detect_list`: one UAV's scene channel -> its ``DetectionList`` (one
   :func:`companion.isac.detection.detect` call on that channel alone, tagged with the UAV's own
   navigation state): what each companion process sends as DETECTIONS and what the in-process
   runner computes per UAV (bit-identical; :func:`detection_lists` splits a batched call, whose
   joint sweeps over all sensors differ in the last bits);
2. MUAV side, :func:`reject_friends`: the formation's own echoes gated out
   (:mod:`companion.tracking.friends`, counted);
3. :func:`associate_scan`: track prediction gate + per-sensor assignment, ghost rejection, then
   initiation from the rest (:mod:`companion.tracking.associate`); a new object on a track that
   got no update is that track's update (:func:`merge_births`);
4. :func:`companion.tracking.tracks.update_tracks`: M-of-N confirmation, deletion, both mirror
   hypotheses of ambiguous fixes;
5. :func:`pipeline_tracks`: the confirmed tracks as the :class:`~companion.pipeline.types.Track`
   records plan / guide consume (``index`` = the tracker's track id).

No ground truth: the obstacle's identity is never read.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from companion.isac.detection import detect
from companion.pipeline.types import Track
from companion.scenario import SensingSpec
from companion.tracking.associate import (AssociationConfig, assign_to_tracks, confirm_track_set, initiate,
                                          range_ambiguous, track_distances)
from companion.tracking.friends import FriendGate, friend_mask
from companion.tracking.records import Candidate, DetectionList, Scan, TrackerEvent, TrackState
from companion.tracking.tracks import TrackerConfig, coast_tracks, hypotheses, update_tracks


@dataclass(frozen=True)
class LabelFreeConfig:
    """Settings of the label-free stage (each documented in its module)."""

    friends: FriendGate = FriendGate()
    association: AssociationConfig = AssociationConfig()
    tracker: TrackerConfig = TrackerConfig()
    max_range_m: float = float("inf")          #: unambiguous range of the DM-RS map (friend folding), m

    @classmethod
    def from_sensing(cls, sensing: SensingSpec, max_range_m: float = float("inf"),
                     nav_pos_sigma_m: float = 0.0, nav_vel_sigma_mps: float = 0.0) -> "LabelFreeConfig":
        """The scenario's limits (``track_max_eps_p_m``, ``accel_var_m2ps4``, deletion after
        ``track_timeout_s / period_s`` misses) and the stated navigation error (per axis, per UAV,
        independent). The friend gate keeps a floor of 0.1 m / 0.05 m/s (a formation's shared states
        are never exact); the fusion takes the stated figure as it is, like the labelled pipeline
        (0: exact). Measured: 0.1 m of independent position error alone turns the absolute model's
        ~0.5 m eps_P at 400 m into 60-180 m (the ranges' CRLB is 2.7 mm at 20 dB). Over ground clutter
        (``sensing.clutter``: the sensor is told it flies over clutter) detections in the ground
        Doppler band seed no new object (:mod:`companion.tracking.clutter`)."""
        k = max(1, int(round(sensing.track_timeout_s / sensing.period_s)))
        sp, sv = max(nav_pos_sigma_m, 0.1), max(nav_vel_sigma_mps, 0.05)
        return cls(FriendGate(nav_pos_sigma_m=sp, nav_vel_sigma_mps=sv),
                   AssociationConfig(nav_pos_var_m2=float(nav_pos_sigma_m) ** 2,
                                     ground_seed_gate=bool(getattr(sensing, "clutter", False))),
                   TrackerConfig(k_delete=k, max_eps_p_m=sensing.track_max_eps_p_m,
                                 accel_var_m2ps4=sensing.accel_var_m2ps4), float(max_range_m))


def labelfree_config(scn, config) -> LabelFreeConfig:
    """The stage's settings for scenario ``scn`` (DmrsConfig ``config``: the unambiguous range), with
    the scenario's stated GPS noise as the navigation error when it has navigation errors. The one
    call of the in-process runner and the MUAV process."""
    env = scn.environment
    sp = float(getattr(env, "gps_noise_m", 0.0) or 0.0) if env.has_navigation_error else 0.0
    return LabelFreeConfig.from_sensing(scn.sensing, config.max_range_m, nav_pos_sigma_m=sp)


def empty_list(uav_id: int, time_s: float, position_enu_m, velocity_enu_mps) -> DetectionList:
    """A UAV's list with no detection (it still carries the sensor's state: its friend echo)."""
    z = np.zeros(0)
    return DetectionList(int(uav_id), float(time_s), position_enu_m, velocity_enu_mps, z, z, z, z, z,
                         np.zeros(0, bool))


@dataclass(frozen=True)
class TrackerMemory:
    """What the label-free stage carries between sensing instants."""

    tracks: tuple[TrackState, ...] = ()
    next_id: int = 1


@dataclass(frozen=True)
class LabelFreeResult:
    """One sensing instant of the label-free stage: the new memory, its events and counts."""

    memory: TrackerMemory
    events: tuple[TrackerEvent, ...]
    n_detections: int
    n_friend_gated: int
    n_track_gated: int                         #: detections taken by track updates
    n_new: int                                 #: births (new tentative tracks)
    n_unused: int                              #: detections left (false alarms, clutter, ghosts' parts)
    candidates: tuple[Candidate, ...] = ()     #: this scan's accepted candidates (updates then births)
    friend_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    association_cpu_s: float = 0.0             #: thread CPU time of steps 2-4
    scan: Scan | None = None                   #: the friend-free scan the candidates' detections index


def detection_lists(batch, uav_ids: Sequence[int], time_s: float, position_enu_m, velocity_enu_mps
                    ) -> list[DetectionList]:
    """Step 1 (companion side): one :class:`DetectionList` per batch row ``p`` (UAV ``uav_ids[p]``,
    its navigation state ``position_enu_m[p]`` / ``velocity_enu_mps[p]``, ENU m, m/s)."""
    pos, vel = np.asarray(position_enu_m), np.asarray(velocity_enu_mps)
    return [DetectionList.from_batch(batch, p, int(u), time_s, pos[p], vel[p]) for p, u in enumerate(uav_ids)]


def detect_list(channel, config, convention: str, uav_id: int, time_s: float, position_enu_m,
                velocity_enu_mps) -> DetectionList:
    """Step 1 (one companion): the :class:`DetectionList` of one UAV's scene channel ``[1, M_J, N_J]``
    (or ``[M_J, N_J]``; complex64 as the radio / the mesh hands it over), tagged with the UAV's own
    navigation state (ENU m, m/s). ``config``: the DmrsConfig; ``convention``: the Doppler sign."""
    z = np.asarray(channel)
    z = z[None] if z.ndim == 2 else z
    if z.shape[0] != 1:
        raise ValueError(f"detect_list: one UAV's channel [1, M, N], got {z.shape}")
    batch = detect(z, config, convention=convention)
    return DetectionList.from_batch(batch, 0, int(uav_id), float(time_s), position_enu_m, velocity_enu_mps)


def note_labelfree_variances(variances: dict, res: "LabelFreeResult") -> None:
    """Each UAV's latest (range, range-rate) variance from the detections of this scan's fixes
    (VFEO's per-UAV variances; ``variances`` ``{uav id: (m^2, m^2/s^2)}`` updated in place)."""
    sc = res.scan
    for c in res.candidates:
        for d in c.detections:
            variances[int(sc.uav_ids[int(sc.sensor[d])])] = (float(sc.range_var_m2[d]), float(sc.range_rate_var_m2ps2[d]))


def reject_friends(scan: Scan, cfg: LabelFreeConfig) -> tuple[Scan, np.ndarray]:
    """Step 2: ``(scan without the predicted friend echoes, is_friend [K] bool)``."""
    is_f, _ = friend_mask(scan, cfg.friends, cfg.max_range_m)
    return scan.subset(~is_f), is_f


def associate_scan(scan: Scan, tracks: Sequence[TrackState], cfg: LabelFreeConfig, muav_id: int | None
                   ) -> tuple[dict[int, Candidate], list[Candidate], int, int]:
    """Step 3: ``(updates {track_id: Candidate}, births, detections taken by tracks, unused)``;
    ``tracks`` already predicted to the scan's time."""
    d2 = track_distances(scan, [hypotheses(t) for t in tracks], cfg.association.nav_pos_var_m2)
    sets = assign_to_tracks(d2, scan.sensor)
    free = np.ones(len(scan), dtype=bool)
    updates: dict[int, Candidate] = {}
    order = sorted(range(len(tracks)), key=lambda i: (tracks[i].status != "confirmed", tracks[i].track_id))
    for i in order:                                            # confirmed tracks claim detections first
        dets = [d for d in sets[i] if free[d]]
        c = confirm_track_set(scan, dets, tracks[i].estimate, tracks[i].track_id, cfg.association, muav_id)
        if c is not None:
            updates[tracks[i].track_id] = c
            free[list(c.detections)] = False
    taken = int((~free).sum())
    births, left = initiate(scan, free, cfg.association, muav_id)
    births = merge_births(births, tracks, updates)
    return updates, births, taken, int(left.sum())


#: chi-square 3 dof at 0.999: a new object whose fix lies this close (position Mahalanobis distance)
#: to a track's prediction is that track's update, not a second track on the same object.
BIRTH_MERGE_CHI2: float = 16.27


def merge_births(births: Sequence[Candidate], tracks: Sequence[TrackState], updates: dict[int, Candidate]
                 ) -> list[Candidate]:
    """Births that fall on a track without an update this scan (its gated set failed the chi-square
    test, or the gate missed) update that track instead (``updates`` filled in place); the rest
    are returned. Test: ``d^T (P_track + P_fix)^-1 d <= BIRTH_MERGE_CHI2`` on the position, either
    hypothesis of an ambiguous track."""
    out = []
    for c in births:
        x = c.estimate.position_enu_m
        best, best_d2 = None, BIRTH_MERGE_CHI2
        for tr in tracks:
            if tr.track_id in updates:
                continue
            for hx, hP in hypotheses(tr):
                S = np.asarray(hP)[:3, :3] + np.asarray(c.estimate.covariance)[:3, :3]
                d = x - hx[:3]
                try:
                    d2 = float(d @ np.linalg.solve(S, d))
                except np.linalg.LinAlgError:
                    continue
                if d2 <= best_d2:
                    best, best_d2 = tr.track_id, d2
        if best is None:
            out.append(c)
        else:
            updates[best] = Candidate(c.detections, c.estimate, c.cost, best, c.mirror_state)
    return out


def track_labelfree(lists: Sequence[DetectionList], memory: TrackerMemory, time_s: float, cfg: LabelFreeConfig,
                    muav_id: int | None = None) -> LabelFreeResult:
    """Steps 2-4 at one sensing instant (MUAV side), on the detection lists of the formation
    (every UAV sends one, empty or not: its navigation state predicts its friend echo)."""
    c0 = time.thread_time()
    scan = Scan.from_lists(lists, time_s)
    rest, is_f = reject_friends(scan, cfg)
    tracks = coast_tracks(memory.tracks, time_s, cfg.tracker)
    updates, births, taken, unused = associate_scan(rest, tracks, cfg, muav_id)
    updates, births = flag_range_aliases(rest, tracks, updates, births, cfg)
    new, events, nid = update_tracks(tracks, updates, births, time_s, cfg.tracker, memory.next_id)
    return LabelFreeResult(TrackerMemory(new, nid), tuple(events), len(scan), int(is_f.sum()), taken,
                           len(births), unused, tuple(updates.values()) + tuple(births), is_f,
                           time.thread_time() - c0, rest)


def flag_range_aliases(scan: Scan, tracks: Sequence[TrackState], updates: dict[int, Candidate],
                       births: Sequence[Candidate], cfg: LabelFreeConfig) -> tuple[dict[int, Candidate], list[Candidate]]:
    """Step 3b: the range-alias test (:func:`companion.tracking.associate.range_ambiguous`) on the
    candidates that can confirm a track: births and the updates of tentative tracks (a confirmed
    track is never re-tested)."""
    tentative = {t.track_id for t in tracks if t.status == "tentative"}

    def flag(c: Candidate) -> Candidate:
        amb = range_ambiguous(scan, list(c.detections), cfg.max_range_m, cfg.association, c.estimate)
        return replace(c, range_ambiguous=True) if amb else c

    ups = {tid: (flag(c) if tid in tentative else c) for tid, c in updates.items()}
    return ups, [flag(c) for c in births]


def coast_labelfree(memory: TrackerMemory, time_s: float, cfg: LabelFreeConfig) -> TrackerMemory:
    """Between sensing instants: the tracks predicted (eq. 17)."""
    return TrackerMemory(coast_tracks(memory.tracks, time_s, cfg.tracker), memory.next_id)


def pipeline_tracks(memory: TrackerMemory) -> tuple[Track, ...]:
    """Step 5: the confirmed tracks as plan / guide's :class:`Track` (``index`` = track id). An
    ambiguous track's estimate already carries the covariance covering both hypotheses."""
    return tuple(Track(t.track_id, t.estimate, t.last_fix_s) for t in memory.tracks if t.status == "confirmed")
