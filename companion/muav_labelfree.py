"""The MUAV's label-free track stage (issue 14, ``[sensing] labels = "label-free"``), a mixin of
:class:`companion.muav.Muav`: on sensing cycles the DETECTIONS of the companions (unlabelled CFAR
lists, each with its sensor's STATE) go through
:func:`companion.pipeline.track_labelfree.track_labelfree` (friend-echo gate, cross-sensor
association, M-of-N tracks: the in-process runner's call), between them the tracks are predicted
(:func:`~companion.pipeline.track_labelfree.coast_labelfree`). Plan / guide / OBSTACLES get the
confirmed tracks (``index`` = the tracker's id). No truth: the record keeps the tracks by id
(:data:`LF_ROWS`); the merge credits them to obstacles (``sitl.mission.labelfree_record``).
"""

from __future__ import annotations

import numpy as np

from companion import events as ev
from companion.isac.dmrs import DmrsConfig
from companion.mesh import bounds
from companion.pipeline.track_labelfree import (TrackerMemory, coast_labelfree, empty_list, labelfree_config,
                                                note_labelfree_variances, pipeline_tracks, track_labelfree)

#: Per-cycle rows of the label-free tracks the MUAV published (OBSTACLES), by slot (track id order;
#: NaN where a slot is empty): id, state (ENU m, m/s), covariance, last fix time.
LF_ROWS: tuple[str, ...] = ("lf_track_id", "lf_track_state_enu", "lf_track_cov", "lf_track_last_fix_s")
#: Slots per cycle (the most tracks one OBSTACLES message carries).
LF_SLOTS: int = bounds.MAX_TRACKS


def lost_list_stand_ins(lists: dict, states: dict, time_s: float) -> dict:
    """``{uav: DetectionList}``: an empty list at the UAV's STATE (position ENU m, velocity m/s) for
    every UAV of ``states`` with no list in ``lists`` (its DETECTIONS lost or delayed on a link).

    Why: the friend gate predicts each formation member's echo from the scan's sensor states
    (:func:`companion.tracking.friends.friend_mask`). A UAV whose list is missing would drop out of
    that prediction, and its airframe echo in the other maps (the strongest return there is) could
    be associated and confirmed as an obstacle. Its delayed list is not used: its detections
    belong to an earlier instant (the tracker fuses one instant per scan), and an empty list adds no
    miss (the association has no per-sensor detection probability)."""
    return {u: empty_list(u, time_s, np.asarray(s.position_enu_m, dtype=np.float64),
                          np.asarray(s.velocity_enu_mps, dtype=np.float64))
            for u, s in sorted(states.items()) if u not in lists}


class LabelFreeMuav:
    """The label-free part of the MUAV (a mixin: the process owns ``scn``, ``events``, ``rows``,
    ``variances``)."""

    def init_labelfree(self) -> None:
        self.labelfree = self.scn.sensing.labels == "label-free"
        self.lf_cfg = labelfree_config(self.scn, DmrsConfig.paper_table1()) if self.labelfree else None
        self.lf_memory = TrackerMemory()
        if self.labelfree:
            for name in LF_ROWS:
                self.rows[name] = []

    def track_labelfree(self, k: int, t: float, sensing: bool, lists: dict, muav_id: int,
                        states: dict | None = None) -> tuple:
        """This cycle's confirmed tracks (plan / guide / OBSTACLES): on a sensing cycle with at least
        one DETECTIONS list the stage runs on the lists received (one per UAV, empty ones included),
        else the tracks are predicted. A UAV of ``states`` (this cycle's STATEs, the lost ones
        propagated: ``failsafe_states``) whose list a link dropped or delayed past this scan
        (``[links] zenoh.detections``) takes part with an empty list at its STATE
        (:func:`lost_list_stand_ins`). Events: ``track-tentative / -confirmed / -deleted`` and one
        ``labelfree-scan`` per scan (counts and CPU; its metrics fields are filled by the merge,
        which has the truth: -1 / () here)."""
        if sensing and lists:
            got = {u: m.detections for u, m in lists.items()}
            stand_in = lost_list_stand_ins(got, states or {}, t)
            res = track_labelfree([{**got, **stand_in}[u] for u in sorted({**got, **stand_in})], self.lf_memory,
                                  t, self.lf_cfg, muav_id)
            self.lf_memory = res.memory
            note_labelfree_variances(self.variances, res)
            self.events.extend(e.as_dict() for e in res.events)
            tracks = pipeline_tracks(self.lf_memory)
            self.events.append(ev.LabelFreeScan(
                t, detections=res.n_detections, friend_gated=res.n_friend_gated, track_gated=res.n_track_gated,
                births=res.n_new, unused=res.n_unused, confirmed=len(tracks), unmatched_confirmed=-1,
                confirmed_ids=tuple(int(tr.index) for tr in tracks), matched_ids=(), friend_confirmed=-1,
                detect_cpu_ms=float("nan"), association_cpu_ms=1e3 * res.association_cpu_s, lists=len(got),
                lists_lost=len(stand_in)).as_dict())
            return tracks
        self.lf_memory = coast_labelfree(self.lf_memory, t, self.lf_cfg)
        return pipeline_tracks(self.lf_memory)

    def record_labelfree(self, sent) -> None:
        """Rows :data:`LF_ROWS` of what OBSTACLES(k) carried (``sent``: TrackMsg, float64 as the codec)."""
        ids = np.full(LF_SLOTS, np.nan)
        xs = np.full((LF_SLOTS, 6), np.nan)
        cov = np.full((LF_SLOTS, 6, 6), np.nan)
        lf = np.full(LF_SLOTS, np.nan)
        for i, tr in enumerate(sorted(sent, key=lambda m: m.index)[:LF_SLOTS]):
            ids[i] = tr.index
            xs[i, :3] = tr.estimate.position_enu_m
            xs[i, 3:] = tr.estimate.velocity_enu_mps
            cov[i] = tr.estimate.covariance
            lf[i] = tr.last_fix_s
        for name, v in zip(LF_ROWS, (ids, xs, cov, lf)):
            self.rows[name].append(v)
