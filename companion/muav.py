"""MUAV process of the multi-process mission: fusion, formation planning and VFT allocation.

Per cycle ``k`` (after TICK(k)) it waits for the STATE(k) of every present companion
(presence = their liveliness tokens) and, on sensing cycles, their REPORTS(k); then
(the pure stages of :mod:`companion.pipeline`, the same calls as the in-process runner):

1. per obstacle (the echo's association travels with each report): TWLS fusion
   (``fuse_reports``, eq. 40-55) with the eq. (17) prediction of its track as prior,
   reports in UAV-id order, the MUAV's own report as reference (eq. 40-41);
2. tracks: a fix replaces the track, otherwise the track is predicted (eq. 17, growing
   covariance) and dropped after ``sensing.track_timeout_s`` without a fix or beyond the
   stated uncertainty limits (:mod:`companion.pipeline.track`; no truth anywhere);
3. the VFTs of the PRESENT UAVs (eq. 10-12 on the sub-formation: a UAV that joins or is
   lost changes P, and the remaining ones are re-spread uniformly on the circle: the
   paper's variable formation size) and, on sensing cycles, the VFEO decision
   (``plan_targets``, eq. 56-59). Deviation (``vfeo.reject_worse``, default; decided in
   ``companion.pipeline.plan.plan_targets`` so the in-process runner does the same): a VFEO result whose own eps_P
   is not below the nominal formation's predicted eps_P is rejected (event ``vfeo-rejected``,
   nominal VFTs kept): in the fixedwing scenario the optimum of eq. (59) is out of reach of
   fixed-wing UAVs within one sensing period and applying it sent two UAVs 60 m off
   their VFTs for 15 s (measured, 400 s lockstep run);
4. publishes VFTS(k) (slot NOW: VFTs at t_k; AHEAD: at t_k + look-ahead, the follower's
   target; PLAN: VFEO's decision for t_k + period, sensing cycles), OBSTACLES(k)
   (tracks with their 6x6 covariance), then DONE(k).

Record (``muav.npz`` / ``muav.json`` in ``--run-dir``): VFTs, following error per UAV,
obstacle estimates and eps_P, events (vfeo, track-new/lost, join/leave, reallocation), and what
VFTS / OBSTACLES carried (:data:`IDENTITY_ROWS`: AHEAD and PLAN VFTs, track states, covariances
and last-fix times).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from companion import events as ev
from companion.failsafe import propagate_state
from companion.fusion import formation_crlb as fc
from companion.guidance.air_leader import advance_leader, leader_path_for
from companion.guidance.wind import FormationWind
from companion.lifecycle import hard_exit, run_guarded
from companion.mesh import bounds, codec
from companion.mesh.proc import MeshProcess, add_common_args
from companion.muav_labelfree import LabelFreeMuav
from companion.pipeline.nav_cov import nav_sensor_cov_m2
from companion.pipeline.followers import follower_lookahead_s, make_follower
from companion.pipeline.plan import (
    formation_max_speed_mps,
    nominal_targets,
    plan_targets,
)
from companion.pipeline.track import (
    fuse_groups,
    group_reports,
    note_variances,
    update_tracks,
    variances_for,
)
from companion.pipeline.types import MissionState, Track
from companion.usage import UsageParser, guarded


#: Per-cycle rows of what the MUAV published, for the identity check (see :meth:`Muav._record_published`).
IDENTITY_ROWS: tuple[str, ...] = ("vft_ahead_enu_m", "vft_plan_enu_m", "vfeo_triggered", "track_state_enu",
                                  "track_cov", "track_last_fix_s")


def formation_changes(t: float, states: dict, old_out: set[int]) -> tuple[set[int], list[dict]]:
    """``(out, events)``: the UAVs whose STATE says they are out of the formation (a companion that
    gave up authority, issue 12) and a ``uav-released`` / ``uav-engaged`` event per change from
    ``old_out``. A UAV that was out and now has no STATE at all (lost: its companion died, e.g. after
    a ground impact) gets no event here: its loss is reported by presence (issue 13 row 1: this was
    a ``KeyError`` that killed the MUAV)."""
    out = {u for u in states if not getattr(states[u], "in_formation", True)}
    events = [(ev.UavReleased if u in out else ev.UavEngaged)(t, u, states[u].authority).as_dict()
              for u in sorted(out ^ old_out) if u in states]
    return out, events


class Muav(LabelFreeMuav, MeshProcess):
    REALTIME_SKIP_AHEAD = True      # issue 12: behind the wall clock, skip to the present TICK

    def __init__(self, args) -> None:
        super().__init__("muav", 1, args)
        scn = self.scn
        # issue 15: the ground path, or the air-mass leader advanced each cycle on the formation's wind
        self.leader_path = leader_path_for(scn.leader, scn.duration_s + 10.0)
        self.formation_wind = FormationWind()
        self.nav_cov = nav_sensor_cov_m2(scn.sensing, scn.environment)     # issue 15: navigation term of the fix
        # VFTS AHEAD at the companions' follower's own look-ahead (the in-process runner's value)
        self.look_s = follower_lookahead_s(make_follower(scn), scn)
        self.v_max = formation_max_speed_mps(scn)
        self.sense_every = int(round(scn.sensing.period_s / scn.dt_s))
        self.tracks: dict[int, Track] = {}           # association label -> track
        self.variances: dict[int, tuple[float, float]] = {}   # uav -> latest (range, rate) variance
        self.plan = None
        self._subs: dict[tuple[int, ...], object] = {}
        self.rows: dict[str, list] = {k: [] for k in ("time_s", "vft_enu_m", "following_error_m", "present",
                                                       "obstacle_est_enu_m", "obstacle_eps_p_m", "n_reports",
                                                       *IDENTITY_ROWS)}
        self.init_labelfree()         # issue 14: [sensing] labels = "label-free" (companion.muav_labelfree)
        #: the inbox kind of the companions' sensing messages: REPORTS, or DETECTIONS when label-free
        self.sense_kind = "detections" if self.labelfree else "report"
        for key in (self.keys.state("*"), self.keys.detections("*") if self.labelfree else self.keys.report("*"),
                    self.keys.tick):
            self.subscribe(key)
        self.alive()
        self._last_present: tuple[int, ...] | None = None
        self._out_of_formation: set[int] = set()
        # issue 8 failsafes (issue 13: in every mission)
        self._silent: dict[int, float] = {}      # uav -> time of its last STATE
        self._dropped: set[int] = set()
        self._starved = False                    # this sensing cycle lost reports (< 4 left)

    def sub_scenario(self, ids: tuple[int, ...]):
        """The scenario restricted to the present UAVs (VFTs re-spread on the circle)."""
        s = self._subs.get(ids)
        if s is None:
            scn = self.scn
            keep = [i for i, u in enumerate(scn.uavs) if u.uav_id in ids]
            offs = tuple(scn.altitude_offsets_m[i] for i in keep) if scn.altitude_offsets_m else ()
            muav = scn.muav_id if scn.muav_id in ids else ids[0]
            s = scn.replace(uavs=tuple(scn.uavs[i] for i in keep), altitude_offsets_m=offs, muav_id=muav)
            self._subs[ids] = s
        return s

    def run(self) -> int:
        return self.run_cycles(self._cycle)

    def _cycle(self, k: int, t: float, states: dict, wait_s) -> None:
        reports = {}
        if k % self.sense_every == 0:
            # expect the reports of those whose STATE reached us (before any link impairment:
            # lockstep never waits for a packet an impaired link dropped)
            seen = self.raw_seen("state", k)
            reports, _ = self.wait(self.sense_kind, k, lambda: self.companions() & seen, wait_s)
            self._starved = len(reports) < len(self.raw_seen(self.sense_kind, k)) and len(reports) < 4
        else:
            self._starved = False
        states = self.failsafe_states(t, states)     # issue 13 item 2: in every mission
        self.step(k, t, states, reports)

    def failsafe_states(self, t: float, states: dict) -> dict:
        """Issue 8 (lost reports): a present UAV whose STATE this cycle was lost on its link flies
        on, for the MUAV, at its last known state propagated with constant velocity (eq. 17's
        motion model) for up to ``failsafe.state_timeout_s``; after that it leaves the formation
        (its VFT is re-allocated) until a STATE arrives again. Events: ``reports-lost`` (nothing for
        ``failsafe.muav_timeout_s``), ``uav-dropped`` (after ``state_timeout_s``), ``reports-restored``.
        If nobody is heard (the MUAV is partitioned) the formation is kept as it was."""
        fs = self.scn.failsafe
        out = dict(states)
        for u in sorted(self.companions()):
            last = self.latest.get(("state", u))
            if u in states:
                if u in self._silent:
                    self.events.append(ev.ReportsRestored(t, u, t - self._silent.pop(u)).as_dict())
                continue
            if last is None:
                continue
            age = t - last.time_s
            if age > fs.muav_timeout_s + 1e-9 and u not in self._silent:
                self._silent[u] = last.time_s
                self.events.append(ev.ReportsLost(t, u, last.time_s).as_dict())
            if age <= fs.state_timeout_s + 1e-9 or not states:
                out[u] = replace(last, time_s=t,
                                 position_enu_m=propagate_state(last.position_enu_m, last.velocity_enu_mps, age))
            elif u not in self._dropped:
                self._dropped.add(u)
                self.events.append(ev.UavDropped(t, u, age).as_dict())
        for u in sorted(self._dropped & set(states)):
            self._dropped.discard(u)
        return out

    # ------------------------------------------------------------------ the cycle (pure calls)
    def step(self, k: int, t: float, states: dict, reports: dict) -> None:
        scn = self.scn
        # issue 15: the leader in the air mass (a no-op on a ground path)
        advance_leader(self.leader_path, self.formation_wind, t,
                       ((m.velocity_enu_mps, m.airspeed_mps, m.yaw_rad) for _, m in sorted(states.items())))
        # issue 12: a UAV whose companion gave up authority (released) is out of the
        # formation like a lost one: its VFT is reallocated over the others
        out, changes = formation_changes(t, states, self._out_of_formation)
        if out != self._out_of_formation:
            self.events.extend(changes)
            self._out_of_formation = out
        ids = tuple(u for u in scn.uav_ids if u in states and u not in out)
        if not ids:
            return
        if ids != self._last_present:
            if self._last_present is not None:
                self.events.append(ev.Reallocate(t, tuple(ids), tuple(sorted(set(self._last_present) - set(ids))),
                                                 tuple(sorted(set(ids) - set(self._last_present)))).as_dict())
            self._last_present = ids
        sub = self.sub_scenario(ids)
        pos = np.array([states[u].position_enu_m for u in ids])
        vel = np.array([states[u].velocity_enu_mps for u in ids])
        # 1-2: fuse and track (the pipeline's stages, as the in-process runner)
        sensing = k % self.sense_every == 0
        if self.labelfree:          # issue 14: unlabelled detections -> the label-free tracker
            n_rep = sum(len(m.detections) for m in reports.values())
            tracks = self.track_labelfree(k, t, sensing, reports, sub.muav_id, states)
        else:
            n_rep = sum(len(m.reports) for m in reports.values())
            tracks = self._track_labelled(t, reports, sub)
        self._plan_and_publish(k, t, ids, sub, pos, vel, tracks, n_rep)

    def _track_labelled(self, t: float, reports: dict, sub) -> tuple:
        """Stages 1-2 with the echo's association labels (fuse per label, then the tracks)."""
        scn = self.scn
        tracks_in = tuple(self.tracks[j] for j in sorted(self.tracks))
        fixes, events = {}, []
        if reports:
            groups = group_reports({u: (m.obstacle_indices, m.reports) for u, m in reports.items()})
            groups = {j: r for j, r in groups.items() if 0 <= j < len(scn.obstacles)}
            fixes, events = fuse_groups(groups, tracks_in, t, scn.sensing, sub.muav_id, self.nav_cov)
            for j in fixes:
                note_variances(self.variances, groups[j])
        starved = scn.sensing.period_s if self._starved else 0.0   # issue 8: lost reports do not time out a track
        tracks, tev = update_tracks(tracks_in, fixes, t, scn.sensing, starved_s=starved)
        names = [o.name for o in scn.obstacles]
        self.events.extend(e.as_dict(names) for e in events + tev)
        self.tracks = {tr.index: tr for tr in tracks}
        return tracks

    def _track_name(self, index: int) -> str:
        """An obstacle's name (labelled) or the label-free tracker's id ``T<n>``."""
        if self.labelfree:
            return f"T{index}"
        names = [o.name for o in self.scn.obstacles]
        return names[index] if 0 <= index < len(names) else str(index)

    def _plan_and_publish(self, k: int, t: float, ids, sub, pos, vel, tracks, n_rep: int) -> None:
        scn = self.scn
        # 3: VFTs and VFEO
        rv, vv = variances_for(ids, self.variances, scn.sensing.snr_db)
        now = nominal_targets(sub, self.leader_path, t)
        if self.plan is not None and self.plan.vfeo_triggered and abs(self.plan.targets.time_s - t) < 1e-9 \
                and self.plan.targets.uav_ids == ids:
            now = self.plan.targets
        if k % self.sense_every == 0:
            st = MissionState(step=k, time_s=t, position_enu_m=pos, velocity_enu_mps=vel, dyn_state=None,
                              targets=now, tracks=tracks, range_var_m2=rv if tracks else None, rate_var_m2ps2=vv)
            self.plan = plan_targets(sub, self.leader_path, st, t + scn.sensing.period_s, self.v_max)
            if self.plan.error:
                self.events.append(ev.VfeoError(t, str(self.plan.error)).as_dict())
            pl = self.plan
            if pl.rejected:      # VFEO's optimum no better than the uniform VFTs (vfeo.reject_worse)
                self.events.append(ev.VfeoRejected(t, self._track_name(pl.obstacle_index), pl.predicted_eps_p_m,
                                                   pl.vfeo_eps_p_m).as_dict())
            if self.plan.vfeo_triggered:
                self.events.append(ev.Vfeo(t, self._track_name(self.plan.obstacle_index),
                                          self.plan.predicted_eps_p_m, self.plan.vfeo_eps_p_m).as_dict())
            pl = self.plan
            self.node.publish(self.keys.vfts, codec.VftsMsg(1, k, pl.targets, pl.vfeo_triggered,
                                                            pl.predicted_eps_p_m, pl.vfeo_eps_p_m, codec.SLOT_PLAN))
        ahead = nominal_targets(sub, self.leader_path, t + self.look_s)
        if self.plan is not None and self.plan.vfeo_triggered and scn.vfeo.mode == "vft" \
                and self.plan.targets.uav_ids == ids:
            ahead = self.plan.targets
        self.node.publish(self.keys.vfts, codec.VftsMsg(1, k, now, slot=codec.SLOT_NOW))
        self.node.publish(self.keys.vfts, codec.VftsMsg(1, k, ahead, slot=codec.SLOT_AHEAD))
        sent = self.publishable(t, tracks)
        self.node.publish(self.keys.obstacle, codec.ObstaclesMsg(1, k, t, sent))
        # record
        P, O = len(scn.uav_ids), len(scn.obstacles)
        col = {u: i for i, u in enumerate(scn.uav_ids)}
        vft = np.full((P, 3), np.nan)
        fe = np.full(P, np.nan)
        present = np.zeros(P, dtype=bool)
        for i, u in enumerate(ids):
            vft[col[u]] = now.targets_enu_m[i]
            fe[col[u]] = float(np.linalg.norm(now.targets_enu_m[i] - pos[i]))
            present[col[u]] = True
        oe = np.full((O, 3), np.nan)
        ee = np.full(O, np.nan)
        for tr in tracks if not self.labelfree else ():     # label-free: by id (LF_ROWS), credited at the merge
            oe[tr.index] = tr.estimate.position_enu_m
            ee[tr.index] = float(fc.eps_p(tr.estimate.covariance))
        for name, v in (("time_s", t), ("vft_enu_m", vft), ("following_error_m", fe), ("present", present),
                        ("obstacle_est_enu_m", oe), ("obstacle_eps_p_m", ee), ("n_reports", n_rep)):
            self.rows[name].append(v)
        self._record_published(k, ids, ahead, () if self.labelfree else sent)
        if self.labelfree:
            self.record_labelfree(sent)

    def _record_published(self, k: int, ids: tuple[int, ...], ahead,
                          tracks: tuple[codec.TrackMsg, ...]) -> None:
        """Rows :data:`IDENTITY_ROWS`: exactly what VFTS(k) AHEAD / PLAN and OBSTACLES(k) carried
        (float64, as the codec does), for the in-process versus mesh identity check
        (``sitl.mission.replay``). NaN where a UAV was absent, a slot not sent or a label untracked."""
        scn = self.scn
        P, O = len(scn.uav_ids), len(scn.obstacles)
        col = {u: i for i, u in enumerate(scn.uav_ids)}
        va = np.full((P, 3), np.nan)
        vp = np.full((P, 3), np.nan)
        sensing = k % self.sense_every == 0
        for i, u in enumerate(ids):
            va[col[u]] = ahead.targets_enu_m[ahead.uav_ids.index(u)]
            if sensing and u in self.plan.targets.uav_ids:
                vp[col[u]] = self.plan.targets.targets_enu_m[self.plan.targets.uav_ids.index(u)]
        xs = np.full((O, 6), np.nan)
        cov = np.full((O, 6, 6), np.nan)
        lf = np.full(O, np.nan)
        for tr in tracks:
            if 0 <= tr.index < O:
                xs[tr.index, :3] = tr.estimate.position_enu_m
                xs[tr.index, 3:] = tr.estimate.velocity_enu_mps
                cov[tr.index] = tr.estimate.covariance
                lf[tr.index] = tr.last_fix_s
        for name, v in (("vft_ahead_enu_m", va), ("vft_plan_enu_m", vp),
                        ("vfeo_triggered", bool(sensing and self.plan.vfeo_triggered)),
                        ("track_state_enu", xs), ("track_cov", cov), ("track_last_fix_s", lf)):
            self.rows[name].append(v)

    def publishable(self, t: float, tracks) -> tuple:
        """The tracks as TrackMsg, each checked against the codec's bounds before it is sent (a
        sender never publishes what its receivers reject): the track stage's limits keep every
        track inside them, so a failure here is a bug, logged as event ``track-unpublishable``."""
        out = []
        for tr in tracks:
            m = codec.TrackMsg(tr.index, tr.estimate, tr.last_fix_s)
            try:
                bounds.check_track("track", m)
            except codec.CodecError as exc:
                self.events.append(ev.TrackUnpublishable(t, tr.index, str(exc)).as_dict())
                continue
            out.append(m)
        return tuple(out)

    def save(self) -> None:
        self.write_record("muav", {}, {"events": self.events})


def main(argv: list[str] | None = None) -> int:
    ap = add_common_args(UsageParser(prog="skyweave-muav", description=__doc__.split("\n\n")[0]))
    return guarded(lambda: _main(ap, argv))


def _main(ap, argv) -> int:
    args = ap.parse_args(argv)
    return run_guarded("muav", lambda: Muav(args).run())


if __name__ == "__main__":
    hard_exit(main())
