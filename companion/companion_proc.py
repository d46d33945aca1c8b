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
Record: ``uav<id>.npz`` (commands, setpoints, avoidance flags) and ``uav<id>.tlog``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from companion.mesh import codec
from companion.mesh.proc import MeshProcess, add_common_args


def own_fixedwing_accel(pos: np.ndarray, vel: np.ndarray, v_cmd: np.ndarray) -> np.ndarray:
    """``[3]`` ENU m/s^2 for one UAV: the fixed-wing training dynamics' velocity saturation
    (speed band, climb / sink limits, underspeed protection) and first-order velocity loop."""
    from companion import kinetics as K
    from companion.awpf.fixedwing import FixedWingDynamics, velocity_loop_accel

    dyn = _DYN.get("d")
    if dyn is None:
        dyn = _DYN["d"] = FixedWingDynamics()
    dyn.x = np.asarray(K.state_from_velocity(pos[None, :], vel[None, :]), dtype=np.float64)
    v_sat, _ = dyn.saturate_velocity(v_cmd[None, :])
    return velocity_loop_accel(v_sat, vel[None, :])[0]


_DYN: dict = {}


def _load_signing_key(path: str | None) -> bytes | None:
    """The MAVLink signing key of ``--signing-key`` (None: signing off)."""
    if path is None:
        return None
    from companion.signing import load_key

    return load_key(path)


class Companion(MeshProcess):
    def __init__(self, args) -> None:
        super().__init__("companion", args.uav_id, args)
        from companion.awpf.env import DEFAULT_LOOKAHEAD_S
        from companion.isac.dmrs import DmrsConfig
        from companion.link import AutopilotLink
        from companion.mission.runner import make_follower
        from companion.setpoint import AccelSetpointTracker

        scn = self.scn
        if self.ident not in scn.uav_ids:
            raise ValueError(f"--uav-id {self.ident} is not in scenario {scn.name!r} ({scn.uav_ids})")
        self.uid = self.ident
        self.config = DmrsConfig.paper_table1()
        self.follower = make_follower(scn)
        self.look_s = DEFAULT_LOOKAHEAD_S[scn.follower.dynamics]
        self.sense_every = int(round(scn.sensing.period_s / scn.dt_s))
        self.tracker = AccelSetpointTracker()
        run_dir = Path(args.run_dir) if args.run_dir else None
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
        ls = None
        if args.lockstep_port is not None:
            ls = (args.lockstep_host, args.lockstep_port)
        self.link = AutopilotLink(args.mavlink, target_system=args.target_system, lockstep=ls,
                                  tlog=(run_dir / f"uav{self.uid}.tlog") if run_dir else None,
                                  wall_clock_log=args.clock == "realtime",
                                  signing_key=_load_signing_key(args.signing_key))
        self.plan = None
        self.rows: dict[str, list] = {k: [] for k in ("time_s", "pos_enu_m", "vel_enu_mps", "v_cmd_enu_mps",
                                                       "accel_cmd_enu_mps2", "roll_sp_rad", "pitch_sp_rad",
                                                       "thrust_sp", "avoid_active", "airspeed_mps")}
        self.events: list[dict] = []
        self.timing: dict[str, float] = {}      #: wall seconds per phase (diagnostics)
        self._avoid = False
        for key in (self.keys.state("*"), self.keys.echo(self.uid), self.keys.vfts, self.keys.obstacle,
                    self.keys.tick):
            self.subscribe(key)

    # ------------------------------------------------------------------ pieces
    def nav_state(self, k: int, t: float) -> codec.StateMsg:
        from companion import frames

        lp = self.link.last.get("LOCAL_POSITION_NED")
        att = self.link.last.get("ATTITUDE")
        hud = self.link.last.get("VFR_HUD")
        if lp is None or att is None:
            raise RuntimeError(f"UAV {self.uid}: no LOCAL_POSITION_NED / ATTITUDE from the autopilot yet")
        pos = np.asarray(frames.ned_to_enu([lp.x, lp.y, lp.z]), dtype=np.float64)
        vel = np.asarray(frames.ned_to_enu([lp.vx, lp.vy, lp.vz]), dtype=np.float64)
        pos = pos + vel * (t - lp.time_boot_ms / 1000.0) if self.args.clock == "lockstep" else pos
        return codec.StateMsg(self.uid, k, t, pos, vel, float(att.roll), float(att.pitch), float(att.yaw),
                              float(hud.airspeed) if hud is not None else float(np.linalg.norm(vel)))

    def sense(self, k: int, t: float, me: codec.StateMsg, echo: codec.EchoMsg | None) -> codec.ReportsMsg:
        from companion.isac.estimators import estimate_arrays, to_report
        from companion.records import UavState

        if echo is None or echo.channels.shape[0] == 0:
            return codec.ReportsMsg(self.uid, k, t)
        est = estimate_arrays(echo.channels.astype(np.complex128), self.config, self.scn.sensing.estimator,
                              convention=self.scn.sensing.convention)
        st = UavState(uav_id=self.uid, time_s=t, position_enu_m=me.position_enu_m, velocity_enu_mps=me.velocity_enu_mps)
        idx, reps = [], []
        for j in range(len(est)):
            e = est[j]
            if e.snr_db < self.scn.sensing.min_snr_db:
                continue
            idx.append(int(echo.obstacle_indices[j]))
            reps.append(to_report(e, st))
        return codec.ReportsMsg(self.uid, k, t, tuple(idx), tuple(reps))

    def command(self, t: float, states: dict, vfts: dict, obstacles: codec.ObstaclesMsg | None):
        """Own velocity command ``[3]`` from the whole formation's guidance (runner's pure calls)."""
        from companion.mission.runner import PlanResult, Track, guide

        now, ahead = vfts[0].targets, vfts[1].targets
        ids = [u for u in now.uav_ids if u in states and u in ahead.uav_ids]
        if self.uid not in ids:
            raise RuntimeError(f"UAV {self.uid} has no VFT in cycle at {t}")
        rows_now = [now.uav_ids.index(u) for u in ids]
        rows_ahead = [ahead.uav_ids.index(u) for u in ids]
        pos = np.array([states[u].position_enu_m for u in ids])
        vel = np.array([states[u].velocity_enu_mps for u in ids])
        v3 = self.follower(pos, vel, now.targets_enu_m[rows_now], ahead.targets_enu_m[rows_ahead],
                           now.leader_velocity_enu_mps)
        plan = None
        p = self.plan
        if p is not None and p.vfeo_triggered and tuple(p.targets.uav_ids) == tuple(ids):
            plan = PlanResult(p.targets, p.targets, p.predicted_eps_p_m, True, p.vfeo_eps_p_m, -1)
        tracks = tuple(Track(tr.index, tr.estimate, tr.last_fix_s) for tr in (obstacles.tracks if obstacles else ()))
        g = guide(self.scn, pos, vel, v3, plan, tracks, self.scn.dt_s, t)
        i = ids.index(self.uid)
        return g.v_cmd_enu_mps[i], bool(g.avoid_active[i])

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        scn = self.scn
        realtime = self.args.clock == "realtime"
        self.link.handshake()
        if self.link.coord is not None:
            self.link.grant(1)          # first telemetry
        else:
            self.link.wait("LOCAL_POSITION_NED", 5.0)
            self.link.drain()
        self.alive()
        self.presence.wait_for("companion", scn.uav_ids, timeout_s=60.0)
        self.presence.wait_for("muav", [1], timeout_s=60.0)
        me_set = {self.uid}
        self._cpu0 = time.process_time()
        self._thr0 = time.thread_time()
        k = 0
        try:
            while not self.stop.is_set():
                tick = self.wait_tick(k)
                if tick is None or tick.n_steps == 0:
                    break
                t = tick.time_s
                w = 0.7 * scn.dt_s if realtime else None
                c0 = time.perf_counter()
                self.link.drain()
                me = self.nav_state(k, t)
                self.node.publish(self.keys.state(self.uid), me)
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
                    if ok2:
                        self.plan = v2[1]
                c2 = time.perf_counter()
                if 1 in v0 and 1 in v1:
                    v_cmd, avoid = self.command(t, states, {0: v0[1], 1: v1[1]}, ob.get(1))
                else:                       # no VFTs this cycle (real time): hold the velocity
                    v_cmd, avoid = me.velocity_enu_mps, False
                self.actuate(k, t, me, v_cmd, avoid)
                c3 = time.perf_counter()
                if self.link.coord is not None:
                    self.link.grant(int(tick.n_steps))
                c4 = time.perf_counter()
                for name, dt in (("state_sense", c1 - c0), ("wait_mesh", c2 - c1), ("guidance", c3 - c2),
                                 ("grant", c4 - c3)):
                    self.timing[name] = self.timing.get(name, 0.0) + dt
                self.done(k, t)
                self.inbox.forget_before(k)
                k += 1
        finally:
            self.save()
            self.link.close()
            self.close()
        return 0

    def actuate(self, k: int, t: float, me: codec.StateMsg, v_cmd: np.ndarray, avoid: bool) -> None:
        # the aircraft is a fixed wing whatever dynamics the follower was trained for: always the
        # fixed-wing velocity loop (a kinematic (v_cmd - v)/dt would saturate every setpoint)
        accel = own_fixedwing_accel(me.position_enu_m, me.velocity_enu_mps, v_cmd)
        sp = self.tracker.update(t, accel, me.velocity_enu_mps, me.yaw_rad)
        self.link.send_setpoint(sp, t)
        if avoid != self._avoid:
            self.events.append({"kind": "avoid-start" if avoid else "avoid-end", "time_s": t, "uav_id": self.uid})
            self._avoid = avoid
        for name, v in (("time_s", t), ("pos_enu_m", me.position_enu_m), ("vel_enu_mps", me.velocity_enu_mps),
                        ("v_cmd_enu_mps", v_cmd), ("accel_cmd_enu_mps2", accel), ("roll_sp_rad", sp.roll_rad),
                        ("pitch_sp_rad", sp.pitch_rad), ("thrust_sp", sp.thrust), ("avoid_active", avoid),
                        ("airspeed_mps", me.airspeed_mps)):
            self.rows[name].append(v)

    def save(self) -> None:
        if not self.args.run_dir:
            return
        d = Path(self.args.run_dir)
        np.savez(d / f"uav{self.uid}.npz", **{k: np.asarray(v) for k, v in self.rows.items()})
        (d / f"uav{self.uid}.json").write_text(json.dumps(
            {"events": self.events, "mesh": self.node.counter.as_dict(), "mavlink_received": self.link.received,
             "timing_s": self.timing, "cpu_s": time.process_time(), "cpu_loop_s": time.process_time() - getattr(self, "_cpu0", 0.0),
             "cpu_main_thread_loop_s": time.thread_time() - getattr(self, "_thr0", 0.0),
             "presence": self.presence_log}, indent=1, default=float))


def build_parser() -> argparse.ArgumentParser:
    ap = add_common_args(argparse.ArgumentParser(prog="skyweave-companion", description=__doc__.split("\n\n")[0]))
    ap.add_argument("--uav-id", type=int, required=True, help="this UAV's id in the scenario")
    ap.add_argument("--mavlink", required=True,
                    help="pymavlink connection string: udpout:127.0.0.1:5760 (SITL), /dev/ttyAMA0,921600 (serial)")
    ap.add_argument("--target-system", type=int, default=1, help="autopilot's MAVLink system id")
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="MAVLink 2 signing key file shared with the autopilot (default: no signing)")
    ap.add_argument("--lockstep-port", type=int, default=None, help="SITL lockstep port (lockstep clock only)")
    ap.add_argument("--lockstep-host", default="127.0.0.1")
    return ap


def main(argv: list[str] | None = None) -> int:
    import os

    c = Companion(build_parser().parse_args(argv))
    prof = os.environ.get("SKYWEAVE_PROFILE_DIR")
    if prof:                    # diagnostics: cProfile of the companion loop
        import cProfile

        pr = cProfile.Profile(time.process_time)
        try:
            return pr.runcall(c.run)
        finally:
            pr.dump_stats(str(Path(prof) / f"companion{c.uid}.prof"))
    return c.run()


if __name__ == "__main__":
    sys.exit(main())
