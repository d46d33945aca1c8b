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

Modules: this one is the process shell (set-up, the loop, the record, the CLI);
``companion.companion_failsafes`` the failsafes and the authority step; ``companion.companion_cycle``
the per-cycle stages (state, sense, command, actuate).
"""

from __future__ import annotations

import argparse
import cProfile
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink import mavutil

from companion import events as ev
from companion.authority import AuthorityState
from companion.companion_cycle import (  # noqa: F401  (re-exported: the process's public names)
    RELEASED_POS_VAR_M2,
    RELEASED_TRACK_BASE,
    RELEASED_VEL_VAR_M2PS2,
    CompanionCycle,
    released_tracks,
    truth_key,
)
from companion.companion_failsafes import HB_STATUS, MISSION_START_WINDOW_S, CompanionFailsafes  # noqa: F401
from companion.companion_setup import (
    AUTOPILOT_HEARTBEAT_WAIT_S,
    wait_autopilot_heartbeat,
    SetpointRepeater,
    add_authority_args,
    make_authority,
    make_dialect,
    resolve_profile,
    startup_checks,
    stream_rates_hz,
)
from companion.constants import DEFAULT_LOOKAHEAD_S
from companion.isac.dmrs import DmrsConfig
from companion.link import AutopilotLink, StepClock
from companion.lifecycle import hard_exit, run_guarded
from companion.linkfaults import mavlink_channels
from companion.mesh import codec
from companion.mesh.proc import MeshProcess, add_common_args
from companion.pipeline.actuate import Actuator
from companion.pipeline.followers import make_follower
from companion.signing import load_key
from companion.usage import UsageError, UsageParser, guarded


_LOG = logging.getLogger("skyweave.companion")


def _load_signing_key(path: str | None) -> bytes | None:
    """The MAVLink signing key of ``--signing-key`` (None: signing off)."""
    return None if path is None else load_key(path)


#: ArduPlane mode names by custom_mode (pymavlink's table), for the event log.
MODE_NAMES: dict[int, str] = {v: k for k, v in mavutil.mode_mapping_apm.items()}

#: verify the requested stream rates this long after the start (s of link time)
STREAM_CHECK_AFTER_S: float = 5.0
#: realtime: the mesh waits of one cycle together end this fraction of dt after the cycle's start
REALTIME_WAIT_FRACTION: float = 0.7
#: PX4 needs > 2 Hz setpoints: repeat the last one this often when the scenario sets no repeat (s)
PX4_SETPOINT_REPEAT_S: float = 0.2


class Companion(CompanionFailsafes, CompanionCycle, MeshProcess):
    """One UAV's companion process: the shell (set-up, the cycle loop, the record); the failsafes /
    authority step are :class:`CompanionFailsafes`, the per-cycle stages :class:`CompanionCycle`."""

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
        self.actuator = Actuator(self.scn.follower.velocity_loop_tau_s)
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
        #: issue 15: with navigation errors the telemetry is an estimate; the truth is the autopilot's SIM_STATE
        self._sim_truth = scn.environment.has_navigation_error
        self._truth_pub = self._truth_pub or self._sim_truth
        self._mav_fault_log: list[dict] = []
        for key in (self.keys.state("*"), self.keys.echo(self.uid), self.keys.vfts, self.keys.obstacle,
                    self.keys.tick):
            self.subscribe(key)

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
            wait_autopilot_heartbeat(link, AUTOPILOT_HEARTBEAT_WAIT_S)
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
                # realtime: ALL the cycle's mesh waits share 0.7 dt (a silent MUAV must not make the
                # cycle last 4 waits long and push the companion behind the launcher's TICK)
                w_end = time.monotonic() + REALTIME_WAIT_FRACTION * scn.dt_s if realtime else None
                left = (lambda: max(w_end - time.monotonic(), 0.0)) if realtime else (lambda: None)  # noqa: E731
                c0 = time.perf_counter()
                self.link.drain()
                self.autopilot_failsafe(t)
                auth = self.authority_step(k, t)
                if abs(t - self._t0 - STREAM_CHECK_AFTER_S) < 0.5 * scn.dt_s:
                    for s in self.link.verify_streams():
                        self.events.append(ev.StreamShortfall(t, self.uid, str(s)).as_dict())
                me = self.nav_state(k, t)
                self.node.publish(self.keys.state(self.uid), me)
                if self._truth_pub:      # SITL referee: the telemetry before impairment (issue 8) / SIM_STATE (15)
                    self.node.publish(truth_key(self.keys, self.uid), self.truth_state(k, t))
                sensing = k % self.sense_every == 0
                if sensing:
                    echo, _ = self.wait("echo", k, lambda: me_set, left())
                    sensed = self.sense(k, t, me, echo.get(self.uid))
                    self.node.publish(self.keys.detections(self.uid) if isinstance(sensed, codec.DetectionsMsg)
                                      else self.keys.report(self.uid), sensed)
                c1 = time.perf_counter()
                states, _ = self.wait("state", k, self.companions, left())
                want = lambda: {1}  # noqa: E731  (the MUAV)
                v0, _ = self.wait("vfts0", k, want, left())
                v1, _ = self.wait("vfts1", k, want, left())
                ob, _ = self.wait("obstacle", k, want, left())
                if sensing:
                    v2, ok2 = self.wait("vfts2", k, want, left())
                    if 1 in v2:
                        self.plan = v2[1]
                        self._plan_t = t
                c2 = time.perf_counter()
                obs = ob.get(1)
                vf = {0: v0[1], 1: v1[1]} if 1 in v0 and 1 in v1 else None
                # issue 13 item 2: the failsafes run in every mission (not only with [links]): last known
                # values where a link lost them or the MUAV / a companion missed its cycle (realtime or
                # lockstep wait budget); MUAV lost -> held VFTs, then LOITER (docs/faults.md)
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
             "mavlink_rx_dgrams_rejected": self.link.rx_dgrams_rejected, "mavlink_signing": self.link.signing_stats(),
             "timing_s": self.timing, "cpu_s": time.process_time(), "cpu_loop_s": time.process_time() - getattr(self, "_cpu0", 0.0),
             "cpu_main_thread_loop_s": time.thread_time() - getattr(self, "_thr0", 0.0),
             "presence": self.presence_log, "faults": self.fault_events() + self._mav_fault_log,
             "fault_decode_drops": self.fault_decode_drops, "stop_signal": self.signals.signum,
             "authority": {"state": self.auth.state.value, "profile": self.args.profile,
                           "dialect": self.dialect.name, "engage": self.args.engage,
                           "setpoints_sent": self.n_setpoints,
                           "setpoints_repeated": self._repeater.sent if self._repeater is not None else 0,
                           "heartbeats_ignored": getattr(self.link, "hb_ignored", None)}})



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
