"""Track management from measurements only (issue 14, item 3): tentative -> confirmed -> deleted.

- **Confirmation, M of N**: a tentative track is confirmed once it has a fix in ``m_confirm`` of
  its first ``n_confirm`` sensing updates (default 3 of 4, the birth scan included); it is deleted
  (reason ``m-of-n``) as soon as that can no longer happen.
- **Range aliases**: a track is confirmed only on a fix that is not range-ambiguous
  (``Candidate.range_ambiguous``, :func:`companion.tracking.associate.range_ambiguous`); with
  enough hits it stays tentative while its fixes are ambiguous, and is deleted after
  ``k_delete`` consecutive misses like a confirmed one.
- **Deletion** of a confirmed track: ``k_delete`` consecutive misses (reason ``misses``; default 5,
  5 s at the 1 s sensing period, as ``sensing.track_timeout_s``) or a predicted eq. (56)
  ``eps_P`` above ``max_eps_p_m`` (reason ``uncertain``; default the scenario's
  ``sensing.track_max_eps_p_m``).
- **Ambiguity**: a fix reported ``ambiguous`` (mirror image through the formation plane fits as
  well) keeps both hypotheses: the estimate (covariance covering both, as the fusion reports it)
  and ``mirror_state``, predicted along with it (eq. 17); both gate the next scan; the first
  unambiguous fix resolves the track (``mirror_state`` None).
- Track ids are this tracker's counter, never the world's obstacle index.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from companion.fusion import formation_crlb as fc
from companion.fusion.obstacle import predict_estimate, predict_state
from companion.tracking.records import Candidate, TrackerEvent, TrackState


@dataclass(frozen=True)
class TrackerConfig:
    """M-of-N and deletion settings (module doc)."""

    m_confirm: int = 3
    n_confirm: int = 4
    k_delete: int = 5
    max_eps_p_m: float = 100.0
    accel_var_m2ps4: float = 1.0

    def __post_init__(self) -> None:
        if not 1 <= self.m_confirm <= self.n_confirm <= 64:
            raise ValueError(f"need 1 <= m_confirm <= n_confirm <= 64, got {self.m_confirm}, {self.n_confirm}")
        if not 1 <= self.k_delete <= 1000:
            raise ValueError(f"k_delete must be in [1, 1000], got {self.k_delete}")
        if not (np.isfinite(self.max_eps_p_m) and self.max_eps_p_m > 0):
            raise ValueError("max_eps_p_m must be finite and > 0")


def predict_track(track: TrackState, time_s: float, accel_var_m2ps4: float) -> TrackState:
    """Both hypotheses of ``track`` predicted to ``time_s`` (eq. 17)."""
    est = predict_estimate(track.estimate, time_s, accel_var_m2ps4)
    mir = None if track.mirror_state is None else predict_state(track.mirror_state, time_s - track.estimate.time_s)
    return replace(track, estimate=est, mirror_state=mir)


def hypotheses(track: TrackState) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(state [6], covariance [6, 6])]``: the track's estimate, and its mirror image if ambiguous."""
    e = track.estimate
    out = [(np.concatenate([e.position_enu_m, e.velocity_enu_mps]), np.asarray(e.covariance))]
    if track.mirror_state is not None:
        out.append((np.asarray(track.mirror_state), np.asarray(e.covariance)))
    return out


def _confirmable(history: Sequence[bool], cfg: TrackerConfig) -> bool:
    """Can ``m_confirm`` hits in the first ``n_confirm`` updates still happen?"""
    h = list(history)[: cfg.n_confirm]
    return sum(h) + (cfg.n_confirm - len(h)) >= cfg.m_confirm


def update_tracks(tracks: Sequence[TrackState], updates: Mapping[int, Candidate], births: Sequence[Candidate],
                  time_s: float, cfg: TrackerConfig, next_id: int
                  ) -> tuple[tuple[TrackState, ...], list[TrackerEvent], int]:
    """One sensing update. ``tracks``: the live tracks (any time); ``updates``: ``{track_id: Candidate}``
    fixes of gated tracks; ``births``: new candidates (each a new tentative track, id ``next_id``, ...).
    Returns (live tracks in id order, events, the next free id). Deleted tracks are not returned."""
    out: list[TrackState] = []
    events: list[TrackerEvent] = []
    for tr in tracks:
        c = updates.get(tr.track_id)
        if c is not None:
            hist = tr.history + (True,)
            new = replace(tr, estimate=c.estimate, last_fix_s=time_s, history=hist, misses=0,
                          hits=tr.hits + 1, mirror_state=c.mirror_state, n_detections=len(c.detections))
        else:
            new = predict_track(tr, time_s, cfg.accel_var_m2ps4)
            new = replace(new, history=tr.history + (False,), misses=tr.misses + 1)
        if new.status == "tentative":
            if not _confirmable(new.history, cfg):
                events.append(TrackerEvent("track-deleted", time_s, tr.track_id, "m-of-n"))
                continue
            if new.misses >= cfg.k_delete:           # held tentative (range-ambiguous fixes), then lost
                events.append(TrackerEvent("track-deleted", time_s, tr.track_id, "misses"))
                continue
            if sum(new.history[: cfg.n_confirm]) >= cfg.m_confirm and c is not None and not c.range_ambiguous:
                new = replace(new, status="confirmed")
                events.append(TrackerEvent("track-confirmed", time_s, tr.track_id))
        elif new.misses >= cfg.k_delete:
            events.append(TrackerEvent("track-deleted", time_s, tr.track_id, "misses"))
            continue
        if c is None and not float(fc.eps_p(new.estimate.covariance)) <= cfg.max_eps_p_m:
            events.append(TrackerEvent("track-deleted", time_s, tr.track_id, "uncertain"))
            continue
        out.append(new)
    nid = int(next_id)
    for c in births:
        tr = TrackState(nid, "tentative", c.estimate, time_s, time_s, (True,), 0, 1, c.mirror_state,
                        len(c.detections))
        events.append(TrackerEvent("track-tentative", time_s, nid))
        if cfg.m_confirm <= 1 and not c.range_ambiguous:
            tr = replace(tr, status="confirmed")
            events.append(TrackerEvent("track-confirmed", time_s, nid))
        out.append(tr)
        nid += 1
    return tuple(sorted(out, key=lambda t: t.track_id)), events, nid


def coast_tracks(tracks: Sequence[TrackState], time_s: float, cfg: TrackerConfig) -> tuple[TrackState, ...]:
    """Between sensing instants: every track predicted to ``time_s`` (no hit, no miss)."""
    return tuple(predict_track(t, time_s, cfg.accel_var_m2ps4) for t in tracks)
