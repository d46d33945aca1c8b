"""Companion-computer process, one per UAV: MAVLink to its autopilot, Zenoh to the mesh.

Per cycle ``k`` (TICK(k) from the launcher; in lockstep the autopilot is then at t_k):

1. navigation state from the autopilot's telemetry (LOCAL_POSITION_NED, ATTITUDE,
   VFR_HUD), extrapolated to t_k with its velocity -> STATE(k);
2. sensing cycles: its ISAC echo ECHO(k) from the world (on hardware: the radio) ->
   range / range-rate estimation (``companion.isac.estimators``, eq. 29-30 or the
   refined estimator) -> REPORTS(k) to the MUAV;
3. the MUAV's VFTS(k) (now, ahead, plan) and OBSTACLES(k) and the STATE(k) of the
   others -> path follower (AWPF policy or deadbeat, ``runner.follow``), VFEO velocity,
   avoidance + N-HSF and inter-UAV deconfliction (``runner.guide``): the same pure calls
   as the in-process runner, on the whole formation (every companion computes the same
   arrays from the same messages) and its own row is kept;
4. velocity command -> eq. (7)-(9) acceleration (``awpf.fixedwing`` velocity loop with the
   envelope's speed / climb limits) -> ``companion.setpoint.AccelSetpointTracker`` ->
   SET_ATTITUDE_TARGET (GUIDED);
5. lockstep: grant the autopilot the cycle's physics steps (it is the owner of its
   autopilot's time; ``sitl.clock``) and read the telemetry they produced; DONE(k).

Real time (``--clock realtime``, also next to a real autopilot): no grants, the latest
telemetry is used, and waits for the others are bounded by a fraction of the cycle.

Authority (issue 12, ``companion.authority``, docs/authority.md): the companion commands only
while engaged and the autopilot is in its mode (GUIDED / OFFBOARD, ``--autopilot``) and armed;
any mode change it did not ask for releases it. Its state travels in STATE (``authority``): the
MUAV reallocates the VFTs of a released UAV, the others deconflict against its telemetry.
Profiles ``--profile hardware|sitl`` and the start-up checks: ``companion.companion_setup``.
Position: GLOBAL_POSITION_INT about the scenario's geodetic origin, LOCAL_POSITION_NED only when
the autopilot's EKF origin is the mission origin.
Record: ``uav<id>.npz`` (commands, setpoints, avoidance flags) and ``uav<id>.tlog``.
"""

from __future__ import annotations

import argparse
import cProfile
import logging
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from companion import events as ev
from companion.authority import AuthorityState
from companion.authority_link import apply_output, observe_link
from companion.companion_setup import (
    STATUSTEXT_FALLBACK,
    SetpointRepeater,
    add_authority_args,
    make_authority,
    make_dialect,
    nav_fix,
    resolve_profile,
    startup_checks,
    stream_rates_hz,
)
from companion.constants import DEFAULT_LOOKAHEAD_S
from companion.failsafe import (
    leader_turn_rate,
    predict_tracks,
    propagate_state,
    propagate_targets,
    retarget_to_leader,
)
from companion.isac.dmrs import DmrsConfig
from companion.link import AutopilotLink, StepClock
from companion.lifecycle import hard_exit, run_guarded
from companion.linkfaults import mavlink_channels
from companion.mesh import codec
from companion.mesh.proc import MeshProcess, add_common_args
from companion.pipeline.actuate import Actuator
from companion.pipeline.followers import make_follower
from companion.pipeline.guide import guide
from companion.pipeline.sense import sense
from companion.pipeline.types import PlanResult, Track
from companion.records import ObstacleEstimate, UavState
from companion.signing import load_key
from companion.usage import UsageError, UsageParser, guarded


_LOG = logging.getLogger("skyweave.companion")


def _load_signing_key(path: str | None) -> bytes | None:
    """The MAVLink signing key of ``--signing-key`` (None: signing off)."""
    return None if path is None else load_key(path)


#: ArduPlane mode names by custom_mode (pymavlink's table), for the event log.
MODE_NAMES: dict[int, str] = {v: k for k, v in mavutil.mode_mapping_apm.items()}

log = logging.getLogger("companion")

#: our HEARTBEAT.system_status by authority state (what a GCS shows for the companion)
HB_STATUS: dict[AuthorityState, int] = {
    AuthorityState.STANDBY: mavutil.mavlink.MAV_STATE_STANDBY, AuthorityState.ENGAGED: mavutil.mavlink.MAV_STATE_ACTIVE,
    AuthorityState.SUSPENDED: mavutil.mavlink.MAV_STATE_CRITICAL,
    AuthorityState.RELEASED: mavutil.mavlink.MAV_STATE_STANDBY}

#: verify the requested stream rates this long after the start (s of link time)
STREAM_CHECK_AFTER_S: float = 5.0
#: --engage mission-start: the start counts as an engage request for this long while the first
#: telemetry arrives (each refusal is logged; the first accepted one engages) (s)
MISSION_START_WINDOW_S: float = 2.0
#: PX4 needs > 2 Hz setpoints: repeat the last one this often when the scenario sets no repeat (s)
PX4_SETPOINT_REPEAT_S: float = 0.2


class Companion(MeshProcess):
    REALTIME_SKIP_AHEAD = True      # issue 12: behind the wall clock, skip to the present TICK

    def __init__(self, args, step_clock_factory: Callable[[float], StepClock] | None = None) -> None:
        resolve_profile(args)
        super().__init__("companion", args.uav_id, args)

        scn = self.scn
        if self.ident not in scn.uav_ids:
            raise ValueError(f"--uav-id {self.ident} is not in scenario {scn.name!r} ({scn.uav_ids})")
        self.uid = self.ident
        self.config = DmrsConfig.paper_table1()
        self.follower = make_follower(scn)
        self.look_s = DEFAULT_LOOKAHEAD_S[scn.follower.dynamics]
        self.sense_every = int(round(scn.sensing.period_s / scn.dt_s))
        self.actuator = Actuator()
        run_dir = Path(args.run_dir) if args.run_dir else None
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
        if args.clock == "lockstep" and step_clock_factory is None:
            raise UsageError("--clock", "lockstep needs the simulation's step clock (run sitl.lockstep_companion)")
        ls = step_clock_factory(20.0) if step_clock_factory is not None and args.clock == "lockstep" else None
        # issue 12: dialect, authority, mission origin
        self.dialect = make_dialect(args, scn.failsafe.guided_timeout_s)
        self.auth = make_authority(args, scn.failsafe, self.dialect)
        self.origin = scn.origin
        self.link = None
        self.link = AutopilotLink(args.mavlink, target_system=args.target_system, lockstep=ls,
                                  tlog=(run_dir / f"uav{self.uid}.tlog") if run_dir else None,
                                  wall_clock_log=args.clock == "realtime",
                                  signing_key=_load_signing_key(args.signing_key), dialect=self.dialect)
        self._auth_out = None                   # last AuthorityOutput
        self.link.hb_system_status = HB_STATUS[AuthorityState.STANDBY]
        self._last_sp_t = -1e9                  # link time of our last setpoint
        self._stx_seen = None                   # last STATUSTEXT looked at (fallback_reported)
        self._pos_source: str | None = None
        self._t0 = 0.0                          # mission time of cycle 0
        self._armed_seen: bool | None = None
        self._guided_lost: float | None = None  # time the authority went suspended (timeout fallback)
        self._repeater: SetpointRepeater | None = None
        self.plan = None
        self.rows: dict[str, list] = {k: [] for k in ("time_s", "pos_enu_m", "vel_enu_mps", "v_cmd_enu_mps",
                                                       "accel_cmd_enu_mps2", "roll_sp_rad", "pitch_sp_rad",
                                                       "thrust_sp", "avoid_active", "airspeed_mps",
                                                       "setpoint_sent")}
        self.n_setpoints = 0
        if args.signing_key is None:            # issue 13 item 1: an unsigned link is never silent
            _LOG.warning("UAV %d: the autopilot link %s is UNSIGNED (no --signing-key): any process that "
                         "can reach it can arm, disarm or command the autopilot", self.uid, args.mavlink)
            self.events.append(ev.AutopilotLinkUnsigned(0.0, self.uid, str(args.mavlink)).as_dict())
        self.timing: dict[str, float] = {}      #: wall seconds per phase (diagnostics)
        self._avoid = False
        # issue 8: link impairments of the MAVLink link (set up at the first tick) and the failsafes
        self.fs = scn.failsafe
        self._mav_faults = mavlink_channels(scn.link_impairments, scn.seed, self.uid)
        self._plan_t = -1e9
        self._vft = {0: None, 1: None}          # last delivered VftsMsg per slot (now, ahead)
        self._turn_rate = 0.0                   # leader turn rate from the last two NOW VFTs, rad/s
        self._muav_lost: float | None = None    # time the MUAV was declared lost
        self._muav_loiter = False               # VFT hold expired: LOITER until the MUAV is back
        self._obs_last = None
        self._link_lost: float | None = None    # time the autopilot link was declared lost
        self._mode_seen: int | None = None
        self._truth_pub = self._mav_faults[1] is not None
        self._mav_fault_log: list[dict] = []
        for key in (self.keys.state("*"), self.keys.echo(self.uid), self.keys.vfts, self.keys.obstacle,
                    self.keys.tick):
            self.subscribe(key)

    # ------------------------------------------------------------------ failsafes (issue 8)
    def autopilot_failsafe(self, t: float) -> None:
        """Autopilot link lost (no message for ``failsafe.autopilot_timeout_s``: every autopilot
        message counts as a heartbeat, it streams at 10 Hz) / restored, and the mode as seen in the
        autopilot component's HEARTBEAT (events). Who may command: :meth:`authority_step`."""
        fs, link = self.fs, self.link
        age = t - link.last_rx_s
        if self._link_lost is None and age > fs.autopilot_timeout_s + 1e-9:
            self._link_lost = t
            self.events.append(ev.AutopilotLinkLost(t, self.uid, link.last_rx_s).as_dict())
        elif self._link_lost is not None and age <= fs.autopilot_timeout_s + 1e-9:
            self.events.append(ev.AutopilotLinkRestored(t, self.uid, t - self._link_lost).as_dict())
            self._link_lost = None
        mode = link.autopilot_mode
        if mode is not None and mode != self._mode_seen:
            self.events.append(ev.AutopilotMode(t, self.uid, link.autopilot_mode_name, bool(link.armed)).as_dict())
            self._mode_seen = mode
        if link.autopilot_mode is not None and bool(link.armed) != self._armed_seen:
            self.events.append(ev.AutopilotArmed(t, self.uid, bool(link.armed)).as_dict())
            self._armed_seen = bool(link.armed)

    def authority_step(self, k: int, t: float):
        """This cycle's :class:`companion.authority.AuthorityOutput` (issue 12): observation from the
        link, the mode request / STATUSTEXT applied, transitions and refusals into the events."""
        link = self.link
        # our own setpoints starved: we were commanding, yet the last setpoint is older than the
        # autopilot's setpoint timeout (a stalled loop); a lost uplink shows as the SITL's STATUSTEXT
        prev = self._auth_out
        starved = (prev is not None and (prev.may_command or prev.prestream)
                   and t - self._last_sp_t > self.dialect.setpoint_timeout_s + 1e-9)
        stx = link.last.get("STATUSTEXT")
        reported = False
        if stx is not None and stx is not self._stx_seen:
            self._stx_seen = stx
            text = stx.text if isinstance(stx.text, str) else bytes(stx.text).decode("ascii", "replace")
            reported = any(f in text for f in STATUSTEXT_FALLBACK)
        obs = observe_link(link, t, link_lost=self._link_lost is not None, setpoints_starved=starved,
                           hold_mode="LOITER" if self._muav_loiter else None,
                           mission_start=(self.args.engage == "mission-start" and self.auth.state ==
                                          AuthorityState.STANDBY and not self.auth.history
                                          and t <= self._t0 + MISSION_START_WINDOW_S + 1e-9),
                           fallback_reported=reported)
        out = self.auth.step(obs)
        if out.request_mode is not None:
            self.events.append(ev.ModeRequest(t, self.uid, out.request_mode).as_dict())
        self.events += apply_output(link, out, self.uid)
        for tr in out.transitions:      # issue 8's failsafe events: the timeout fallback and its retake
            if tr.to_state == AuthorityState.SUSPENDED:
                self._guided_lost = t
                self.events.append(ev.GuidedLost(t, self.uid, link.autopilot_mode_name).as_dict())
            elif tr.from_state == AuthorityState.SUSPENDED and tr.to_state == AuthorityState.ENGAGED:
                self.events.append(ev.GuidedRestored(
                    t, self.uid, t - (self._guided_lost if self._guided_lost is not None else t)).as_dict())
                self._guided_lost = None
        self._auth_out = out
        link.hb_system_status = HB_STATUS[out.state]
        return out

    def states_failsafe(self, t: float, states: dict) -> dict:
        """The other UAVs' states where their STATE was lost: the last known one propagated with
        constant velocity, for up to ``failsafe.state_timeout_s``."""
        out = dict(states)
        for u in self.companions():
            if u in out:
                continue
            last = self.latest.get(("state", u))
            if last is not None and t - last.time_s <= self.fs.state_timeout_s + 1e-9:
                out[u] = replace(last, time_s=t, position_enu_m=propagate_state(
                    last.position_enu_m, last.velocity_enu_mps, t - last.time_s))
        return out

    def vfts_failsafe(self, t: float, now_msg, ahead_msg):
        """VFTs (now, ahead) for this cycle: the delivered ones, else the last ones propagated with the
        leader's last known motion (:func:`companion.failsafe.propagate_targets`) while the MUAV is
        silent for less than ``failsafe.vft_hold_s``; then None (LOITER, event ``vft-hold-expired``).
        Events ``muav-lost`` (silent for ``muav_timeout_s``) and ``muav-restored``."""
        fs, dt = self.fs, self.scn.dt_s
        if now_msg is not None:
            old = self._vft[0]
            if old is not None and now_msg.cycle > old.cycle:
                self._turn_rate = leader_turn_rate(old.targets, now_msg.targets)
            if old is None or now_msg.cycle >= old.cycle:
                self._vft[0] = now_msg
        if ahead_msg is not None and (self._vft[1] is None or ahead_msg.cycle >= self._vft[1].cycle):
            self._vft[1] = ahead_msg
        last = self._vft[0]
        if last is None or self._vft[1] is None:
            return None
        age = t - last.cycle * dt
        if age > fs.muav_timeout_s + 1e-9 and self._muav_lost is None:
            self._muav_lost = t
            self.events.append(ev.MuavLost(t, self.uid, last.cycle * dt).as_dict())
        if now_msg is not None and self._muav_lost is not None and age <= fs.muav_timeout_s + 1e-9:
            self.events.append(ev.MuavRestored(t, self.uid, t - self._muav_lost, self._muav_loiter).as_dict())
            self._muav_lost = None
            self._muav_loiter = False
        if age > fs.vft_hold_s + 1e-9:
            if not self._muav_loiter:
                self._muav_loiter = True
                self.events.append(ev.VftHoldExpired(t, self.uid, "LOITER").as_dict())
            return None
        out = {}
        for slot in (0, 1):
            m = self._vft[slot]
            tau = t - m.cycle * dt
            if tau > 1e-9 and fs.vft_hold_reference == "planned":
                tt = m.targets.time_s + tau
                path = self._planned_leader_path()
                m = replace(m, targets=retarget_to_leader(m.targets, tt, path.position(tt), path.velocity(tt),
                                                          self.scn.orientation))
            elif tau > 1e-9:
                m = replace(m, targets=propagate_targets(m.targets, m.targets.time_s + tau, self._turn_rate,
                                                         self.scn.orientation))
            out[slot] = m
        return out

    def _planned_leader_path(self):
        """The scenario's virtual-leader path (``failsafe.vft_hold_reference = "planned"``), built once."""
        if getattr(self, "_leader_path", None) is None:
            self._leader_path = self.scn.leader.path(self.scn.duration_s + 60.0)
        return self._leader_path

    def obstacles_failsafe(self, t: float, msg):
        """OBSTACLES for this cycle: the delivered ones, else the last ones predicted to ``t`` with
        eq. (17) and its growing covariance, for up to ``failsafe.obstacle_hold_s``."""
        if msg is not None:
            if self._obs_last is None or msg.cycle >= self._obs_last.cycle:
                self._obs_last = msg
            return msg
        last = self._obs_last
        if last is None or t - last.time_s > self.fs.obstacle_hold_s + 1e-9:
            return None
        return replace(last, time_s=t, tracks=predict_tracks(last.tracks, t, self.scn.sensing.accel_var_m2ps4))

    # ------------------------------------------------------------------ pieces
    def nav_state(self, k: int, t: float, last: dict | None = None) -> codec.StateMsg:
        """STATE(k) in the mission ENU frame (``companion_setup.nav_fix``: GLOBAL_POSITION_INT about
        the scenario origin, or LOCAL_POSITION_NED when the EKF origin is the mission origin),
        extrapolated to t_k in lockstep; carries this companion's authority state."""
        last = self.link.last if last is None else last
        fix = nav_fix(last, self.origin, self.link.gps_origin)
        att = last.get("ATTITUDE")
        hud = last.get("VFR_HUD")
        if fix is None or att is None:
            raise RuntimeError(f"UAV {self.uid}: no position ({nav_fix.__name__}) / ATTITUDE from the autopilot yet")
        pos, vel, boot_s, src = fix
        if src != self._pos_source:
            self.events.append(ev.PositionSource(t, self.uid, src).as_dict())
            log.info("uav %d: position from %s", self.uid, src)
            self._pos_source = src
        pos = pos + vel * (t - boot_s) if self.args.clock == "lockstep" else pos
        auth = self._auth_out.state.value if self._auth_out is not None else "standby"
        return codec.StateMsg(self.uid, k, t, pos, vel, float(att.roll), float(att.pitch), float(att.yaw),
                              float(hud.airspeed) if hud is not None else float(np.linalg.norm(vel)),
                              authority=auth)

    def sense(self, k: int, t: float, me: codec.StateMsg, echo: codec.EchoMsg | None) -> codec.ReportsMsg:
        """Stage 1 of the pipeline on this UAV's echo (:func:`companion.pipeline.sense.sense`)."""
        if echo is None or echo.channels.shape[0] == 0:
            return codec.ReportsMsg(self.uid, k, t)
        st = UavState(uav_id=self.uid, time_s=t, position_enu_m=me.position_enu_m, velocity_enu_mps=me.velocity_enu_mps)
        labels, reps = sense(echo.channels, echo.obstacle_indices, self.config, self.scn.sensing, st)
        return codec.ReportsMsg(self.uid, k, t, labels, reps)

    def command(self, t: float, states: dict, vfts: dict, obstacles: codec.ObstaclesMsg | None):
        """Own velocity command ``[3]`` from the whole formation's guidance (the pipeline's pure calls)."""
        now, ahead = vfts[0].targets, vfts[1].targets
        ids = [u for u in now.uav_ids if u in states and u in ahead.uav_ids]
        if self.uid not in ids:         # not in the MUAV's formation (e.g. dropped after lost reports)
            return None
        rows_now = [now.uav_ids.index(u) for u in ids]
        rows_ahead = [ahead.uav_ids.index(u) for u in ids]
        pos = np.array([states[u].position_enu_m for u in ids])
        vel = np.array([states[u].velocity_enu_mps for u in ids])
        v3 = self.follower(pos, vel, now.targets_enu_m[rows_now], ahead.targets_enu_m[rows_ahead],
                           now.leader_velocity_enu_mps)
        plan = None
        p = self.plan
        fresh = t - self._plan_t < self.scn.sensing.period_s - 1e-9     # a lost PLAN does not linger
        if p is not None and fresh and p.vfeo_triggered and tuple(p.targets.uav_ids) == tuple(ids):
            plan = PlanResult(p.targets, p.targets, p.predicted_eps_p_m, True, p.vfeo_eps_p_m, -1)
        tracks = tuple(Track(tr.index, tr.estimate, tr.last_fix_s) for tr in (obstacles.tracks if obstacles else ()))
        tracks += released_tracks(t, states, ids)
        g = guide(self.scn, pos, vel, v3, plan, tracks, self.scn.dt_s, t)
        i = ids.index(self.uid)
        return g.v_cmd_enu_mps[i], bool(g.avoid_active[i])

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        scn = self.scn
        realtime = self.args.clock == "realtime"
        link = self.link
        link.handshake(set_mode=False)          # issue 12: the mode is requested only once engaged
        link.request_streams(stream_rates_hz(self.args.profile, self.args.engage))
        link.request_origins()
        if link.coord is not None:
            link.grant(1)          # first telemetry
        else:
            for name in ("GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD"):
                link.wait(name, 5.0)
            link.drain()
        sp_hz = 1.0 / (self.fs.setpoint_repeat_s or (PX4_SETPOINT_REPEAT_S if self.dialect.prestream_required
                                                     else scn.dt_s))
        try:
            self.events.append({**startup_checks(link, self.origin, self.dialect, sp_hz, self.uid), "time_s": 0.0,
                                "profile": self.args.profile, "dialect": self.dialect.name,
                                "engage": self.args.engage})
        except ValueError:
            self.save()
            raise
        self.alive()
        self.presence.wait_for("companion", scn.uav_ids, timeout_s=60.0)
        self.presence.wait_for("muav", [1], timeout_s=60.0)
        me_set = {self.uid}
        self._cpu0 = time.process_time()
        self._thr0 = time.thread_time()
        k = 0
        self.start_loop()
        try:
            while not self.stop.is_set():
                tick = self.wait_tick(k)
                if tick is None or tick.n_steps == 0:
                    break
                k = int(tick.cycle)     # realtime: may have skipped stale cycles (MeshProcess.wait_tick)
                t = tick.time_s
                if k == 0:
                    self._t0 = t
                    self.link.step_s = scn.dt_s / max(int(tick.n_steps), 1)
                    self.link.repeat_s = self.fs.setpoint_repeat_s or (
                        PX4_SETPOINT_REPEAT_S if self.dialect.prestream_required else None)
                    if realtime and self.link.repeat_s:
                        self._repeater = SetpointRepeater(self.link, self.link.repeat_s)
                    if any(ch is not None for ch in self._mav_faults):
                        self.link.impair(*self._mav_faults, step_s=self.link.step_s)
                self.link.set_time(t)
                w = 0.7 * scn.dt_s if realtime else None
                c0 = time.perf_counter()
                self.link.drain()
                self.autopilot_failsafe(t)
                auth = self.authority_step(k, t)
                if abs(t - self._t0 - STREAM_CHECK_AFTER_S) < 0.5 * scn.dt_s:
                    for s in self.link.verify_streams():
                        self.events.append(ev.StreamShortfall(t, self.uid, str(s)).as_dict())
                me = self.nav_state(k, t)
                self.node.publish(self.keys.state(self.uid), me)
                if self._truth_pub:      # SITL referee: the telemetry before impairment (issue 8)
                    self.node.publish(truth_key(self.keys, self.uid), self.nav_state(k, t, self.link.truth_last))
                sensing = k % self.sense_every == 0
                if sensing:
                    echo, _ = self.wait("echo", k, lambda: me_set, w)
                    self.node.publish(self.keys.report(self.uid), self.sense(k, t, me, echo.get(self.uid)))
                c1 = time.perf_counter()
                states, _ = self.wait("state", k, self.companions, w)
                want = lambda: {1}  # noqa: E731  (the MUAV)
                v0, _ = self.wait("vfts0", k, want, w)
                v1, _ = self.wait("vfts1", k, want, w)
                ob, _ = self.wait("obstacle", k, want, w)
                if sensing:
                    v2, ok2 = self.wait("vfts2", k, want, w)
                    if 1 in v2:
                        self.plan = v2[1]
                        self._plan_t = t
                c2 = time.perf_counter()
                obs = ob.get(1)
                vf = {0: v0[1], 1: v1[1]} if 1 in v0 and 1 in v1 else None
                if self.rx_faults is not None:  # issue 8: last known values where a link lost them
                    states = self.states_failsafe(t, states)
                    vf = self.vfts_failsafe(t, v0.get(1), v1.get(1))
                    obs = self.obstacles_failsafe(t, obs)
                cmd = self.command(t, states, vf, obs) if vf is not None else None
                if cmd is not None:
                    v_cmd, avoid = cmd
                else:                       # no VFTs this cycle (real time, MUAV lost): hold the velocity
                    v_cmd, avoid = me.velocity_enu_mps, False
                self.actuate(k, t, me, v_cmd, avoid, send=auth.may_command or auth.prestream)
                self.checkpoint()
                c3 = time.perf_counter()
                if self.link.coord is not None:
                    self.link.grant(int(tick.n_steps))
                c4 = time.perf_counter()
                if realtime and c4 - c0 > scn.dt_s:     # diagnostics: a cycle longer than its period
                    self.events.append(ev.LateCycle(t, self.uid, c1 - c0, c2 - c1, c3 - c2,
                                                 time.time() - getattr(tick, "wall_s", time.time())).as_dict())
                for name, dt in (("state_sense", c1 - c0), ("wait_mesh", c2 - c1), ("guidance", c3 - c2),
                                 ("grant", c4 - c3)):
                    self.timing[name] = self.timing.get(name, 0.0) + dt
                for e in self.link.fault_events():
                    self._mav_fault_log.append(e.as_dict())
                self.done(k, t)
                self.forget_before(k)
                k += 1
        finally:
            if self._repeater is not None:
                self._repeater.close()
            self.finish()
        return self.signals.exit_status(0)

    def actuate(self, k: int, t: float, me: codec.StateMsg, v_cmd: np.ndarray, avoid: bool,
                send: bool = True) -> None:
        """Eq. (7)-(9) velocity loop -> setpoint; sent only if ``send`` (the authority's may_command /
        PX4 pre-stream), else the link stops repeating the last one (issue 12). Recorded either way
        (``sent``)."""
        # the aircraft is a fixed wing whatever dynamics the follower was trained for: always the
        # fixed-wing velocity loop (a kinematic (v_cmd - v)/dt would saturate every setpoint)
        accel, sp = self.actuator.update(t, me.position_enu_m, me.velocity_enu_mps, me.yaw_rad, v_cmd)
        if send:
            if self._repeater is not None:
                with self._repeater.lock:
                    self.link.send_setpoint(sp, t)
            else:
                self.link.send_setpoint(sp, t)
            self._last_sp_t = t
            self.n_setpoints += 1
        else:
            self.link.stop_setpoints()
        self.rows["setpoint_sent"].append(bool(send))
        if avoid != self._avoid:
            self.events.append((ev.AvoidStart if avoid else ev.AvoidEnd)(t, self.uid).as_dict())
            self._avoid = avoid
        for name, v in (("time_s", t), ("pos_enu_m", me.position_enu_m), ("vel_enu_mps", me.velocity_enu_mps),
                        ("v_cmd_enu_mps", v_cmd), ("accel_cmd_enu_mps2", accel), ("roll_sp_rad", sp.roll_rad),
                        ("pitch_sp_rad", sp.pitch_rad), ("thrust_sp", sp.thrust), ("avoid_active", avoid),
                        ("airspeed_mps", me.airspeed_mps)):
            self.rows[name].append(v)

    def close(self) -> None:
        """Close the MAVLink link (and its tlog), then the mesh session."""
        try:
            if getattr(self, "link", None) is not None:    # None / unset: failed before the link
                self.link.close()
        finally:
            super().close()

    def save(self) -> None:
        """The final record ``uav<id>.npz`` / ``uav<id>.json`` (atomic, :mod:`companion.recorder`)."""
        self.record.close(self.rows, {
            "events": list(self.events), "mesh": self.mesh_counters(), "mavlink_received": self.link.received,
             "mavlink_rejected": dict(self.link.rx_rejected), "mavlink_rx_dgrams": self.link.rx_dgrams,
             "mavlink_rx_dgrams_rejected": self.link.rx_dgrams_rejected,
             "timing_s": self.timing, "cpu_s": time.process_time(), "cpu_loop_s": time.process_time() - getattr(self, "_cpu0", 0.0),
             "cpu_main_thread_loop_s": time.thread_time() - getattr(self, "_thr0", 0.0),
             "presence": self.presence_log, "faults": self.fault_events() + self._mav_fault_log,
             "fault_decode_drops": self.fault_decode_drops, "stop_signal": self.signals.signum,
             "authority": {"state": self.auth.state.value, "profile": self.args.profile,
                           "dialect": self.dialect.name, "engage": self.args.engage,
                           "setpoints_sent": self.n_setpoints,
                           "setpoints_repeated": self._repeater.sent if self._repeater is not None else 0,
                           "heartbeats_ignored": getattr(self.link, "hb_ignored", None)}})


#: obstacle-track labels of released UAVs: RELEASED_TRACK_BASE + uav id
RELEASED_TRACK_BASE: int = 100_000
#: telemetry position / velocity variance of a released UAV seen as an obstacle (m^2, m^2/s^2)
RELEASED_POS_VAR_M2: float = 1.0
RELEASED_VEL_VAR_M2PS2: float = 1.0


def released_tracks(t: float, states: dict, formation_ids) -> tuple[Track, ...]:
    """Issue 12: every UAV whose STATE says it is out of the formation (released) as an
    obstacle track from its own telemetry (position, velocity; a small diagonal covariance), so the
    formation keeps its separation from it through the avoidance stage (N-HSF, safety radius r_s)."""
    cov = np.diag([RELEASED_POS_VAR_M2] * 3 + [RELEASED_VEL_VAR_M2PS2] * 3)
    out = []
    for u in sorted(states):
        s = states[u]
        if u in formation_ids or getattr(s, "in_formation", True):
            continue
        est = ObstacleEstimate(time_s=t, position_enu_m=s.position_enu_m, velocity_enu_mps=s.velocity_enu_mps,
                               covariance=cov, status="ok", method="telemetry", n_sensors=1)
        out.append(Track(RELEASED_TRACK_BASE + int(u), est, t))
    return tuple(out)


def truth_key(keys, uav_id: int) -> str:
    """SITL only (issue 8): ``skyweave/<m>/uav/<id>/truth``, the UAV's state from its telemetry before
    any link impairment (a StateMsg), for the world's referee when the MAVLink link is impaired."""
    return f"{keys.base}/uav/{int(uav_id)}/truth"


def build_parser() -> argparse.ArgumentParser:
    ap = add_common_args(UsageParser(prog="skyweave-companion", description=__doc__.split("\n\n")[0]))
    ap.add_argument("--uav-id", type=int, required=True, help="this UAV's id in the scenario")
    ap.add_argument("--mavlink", required=True,
                    help="pymavlink connection string: udpout:127.0.0.1:5760 (SITL), /dev/ttyAMA0,921600 (serial)")
    ap.add_argument("--target-system", type=int, default=1, help="autopilot's MAVLink system id")
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="MAVLink 2 signing key file shared with the autopilot (default: no signing)")
    return add_authority_args(ap)


def main(argv: list[str] | None = None, step_clock_factory: Callable[[float], StepClock] | None = None) -> int:
    """Run one companion. ``step_clock_factory(timeout_s)``: the simulation's lockstep clock of this
    UAV's autopilot (only ``sitl.lockstep_companion`` passes one; a real autopilot has none).
    A usage error (bad flag, bad scenario) is one line ``error: <field>: <problem>``, exit 2."""
    return guarded(lambda: _main(argv, step_clock_factory))


def _main(argv, step_clock_factory) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        c = Companion(args, step_clock_factory)
        prof = os.environ.get("SKYWEAVE_PROFILE_DIR")
        if prof:                    # diagnostics: cProfile of the companion loop
            pr = cProfile.Profile(time.process_time)
            try:
                return pr.runcall(c.run)
            finally:
                pr.dump_stats(str(Path(prof) / f"companion{c.uid}.prof"))
        return c.run()

    return run_guarded(f"companion {args.uav_id}", body)


if __name__ == "__main__":
    hard_exit(main())
