"""``skyweave mission run [SCENARIO]``: the multi-process SITL mission over Zenoh.

Starts, as OS processes: one SITL autopilot (``sitl.autopilot``, JSBSim) and one companion
(``companion.companion_proc``) per UAV, the world (``sitl.world``) and the MUAV
(``companion.muav``); the launcher itself holds the embedded Zenoh router
(``tcp/127.0.0.1:<port>``; ``--listen`` for other hosts) and the mission clock:

* lockstep (default): TICK(k) on ``clock/tick``; each companion grants its autopilot the
  cycle's physics steps (``sitl.clock``) after commanding it; the launcher waits for the
  DONE(k) of the world, the MUAV and every present companion before TICK(k+1). Same seed,
  same mission, whatever the machine's load.
* realtime: TICK(k) at wall time ``k * dt``; the autopilots run on the wall clock.

Stops cleanly on Ctrl-C / SIGTERM or when the world, the MUAV or the launcher's clock fails
(every child runs in its own process group and is terminated, then killed; children also
exit when the launcher's pid disappears). A lost companion or autopilot is a lost UAV: the
MUAV reallocates the VFTs and the mission goes on (``--stop-on-uav-loss`` to stop instead).

Run folder (``--out``, default ``out/mission/<scenario>-<UTC time>``)::

    mission.npz / mission.json   the mission record (see :func:`load_run`)
    summary.json                 collision, following error, events, eps_P, timings
    uav<id>.tlog                 per-UAV MAVLink telemetry (mavlogdump.py readable)
    plots/*.png                  3-D trajectories, following error, obstacle error / eps_P, distances
    logs/*.log                   every process's output; world/muav/uav<id>.{npz,json} raw parts
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.mesh.security import tls_endpoint, write_mission_security
from companion.mesh.session import (
    MeshNode,
    PresenceTracker,
    free_tcp_port,
    open_session,
    router_endpoint,
)
from companion.scenario import (  # noqa: F401  (MAX_UAVS: re-exported for tests)
    MAX_UAVS,
    prepare_scenario,
)
from companion.signing import key_path, load_key, write_keys
from sitl.mission.security_defaults import decide, log_warnings, to_tls, write_lockstep_key
from sitl.client import free_udp_pairs
from companion.mesh.lockstep import LAUNCHER_DONE_WAIT_S, missing_dones

REPO_ROOT = Path(__file__).resolve().parents[2]
SITL_RATE_HZ: float = 120.0
STREAMS = ["SR_LOCAL_POS=10", "SR_ATTITUDE=10", "SR_GLOBAL_POS=0", "SR_VFR_HUD=0", "SR_GPS_RAW=0", "SR_SYS_STATUS=0",
           "SR_SYSTEM_TIME=0"]


class MissionFailed(RuntimeError):
    pass


@dataclass
class Child:
    name: str
    cmd: list[str]
    log: Path
    role: str
    uav_id: int = 0
    proc: subprocess.Popen | None = None
    _fh: object = None

    def start(self, env) -> None:
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen(self.cmd, cwd=str(REPO_ROOT), env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def tail(self, n: int = 2000) -> str:
        try:
            return self.log.read_text(errors="replace")[-n:]
        except OSError:
            return ""


@dataclass
class Processes:
    children: list[Child] = field(default_factory=list)

    def stop_all(self, grace_s: float = 5.0) -> None:
        for c in self.children:
            c.signal(signal.SIGTERM)
        end = time.monotonic() + grace_s
        for c in self.children:
            if c.proc is None:
                continue
            try:
                c.proc.wait(max(end - time.monotonic(), 0.05))
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
                c.proc.wait(5.0)
            if c._fh is not None:
                c._fh.close()
                c._fh = None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="skyweave mission run", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="fixedwing",
                    help="scenario name (companion/scenarios/*.toml) or TOML path (default %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="run folder (default out/mission/<scenario>-<time>)")
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--duration", type=float, default=None, help="fly only this many seconds of the scenario")
    ap.add_argument("--dt", type=float, default=None, help="override the guidance period dt_s (s)")
    ap.add_argument("--uavs", type=int, default=None, help="fly the first N UAVs of the scenario (more: copies further back)")
    ap.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    ap.add_argument("--follower", choices=("policy", "deadbeat"), default=None,
                    help="override the scenario's path follower: the AWPF policy (fixedwing default) or the "
                         "analytic law (u_ie(t+L) - u)/L")
    ap.add_argument("--mission", default=None, help="mission name in the key expressions (default: run id)")
    ap.add_argument("--port", type=int, default=None, help="router port (default: a free one)")
    ap.add_argument("--listen", action="append", default=[],
                    help="router listen endpoint (default tcp/127.0.0.1:<port>); repeatable, for other hosts")
    ap.add_argument("--no-router", action="store_true", help="do not embed a router; --connect to an existing one")
    ap.add_argument("--connect", action="append", default=[], help="endpoints the children connect to")
    ap.add_argument("--netns-prefix", default=None, metavar="PREFIX",
                    help="several hosts: run UAV i (autopilot + companion) in network namespace PREFIXuav<id>, the "
                         "world in PREFIXworld, the MUAV in PREFIXmuav (ip netns exec; see scripts/mission_netns)")
    ap.add_argument("--attach", action="store_true",
                    help="start no process: be the router and the mission clock for processes started by hand "
                         "(other hosts, real aircraft); they must use this --mission name and --run-dir")
    ap.add_argument("--kill-companion", default=None, metavar="UID@T",
                    help="test: SIGKILL companion UID at mission time T s (a lost UAV)")
    ap.add_argument("--stop-on-uav-loss", action="store_true", help="stop the mission when a UAV is lost")
    ap.add_argument("--signing", action="store_true",
                    help="MAVLink 2 signing between each companion and its autopilot with fresh per-UAV keys "
                         "(written to RUN/keys/uav<I>.key, I = SITL instance) and the lockstep protocol "
                         "authenticated (RUN/keys/lockstep.key); the DEFAULT (kept for old command lines)")
    ap.add_argument("--no-signing", action="store_true",
                    help="INSECURE: unsigned MAVLink and unauthenticated lockstep (logged warning)")
    ap.add_argument("--signing-keys", type=Path, default=None, metavar="DIR",
                    help="MAVLink 2 signing with the keys DIR/uav<I>.key of `skyweave keygen` (implies --signing)")
    ap.add_argument("--secure", action="store_true",
                    help="mesh security: fresh test CA, certificates and passwords in RUN/security/, the embedded "
                         "router on TLS (mTLS) with user/password authentication and the access control of "
                         "companion.mesh.security (each UAV publishes only under its own keys, only the MUAV "
                         "publishes VFTs / obstacles); default: on whenever an endpoint is not loopback")
    ap.add_argument("--no-secure", action="store_true",
                    help="INSECURE: keep a non-loopback mesh open (logged warning)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def _heading_deg(vel) -> float:
    v = np.asarray(vel, dtype=np.float64)
    return math.degrees(math.atan2(v[0], v[1])) % 360.0     # from north, clockwise


def run(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)

    scn = prepare_scenario(args)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    run_dir = Path(args.out) if args.out else REPO_ROOT / "out" / "mission" / f"{scn.name}-{stamp}"
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "logs").mkdir(exist_ok=True)
    overrides = []
    for flag, v in (("--seed", args.seed), ("--duration", args.duration), ("--uavs", args.uavs), ("--dt", args.dt),
                    ("--follower", args.follower)):
        if v is not None:
            overrides += [flag, str(v)]
    mission = args.mission or f"r{os.getpid()}"
    keys = Keys(mission)
    port = args.port or free_tcp_port()
    listen = args.listen or [router_endpoint(port)]
    connect = args.connect or ([router_endpoint(port)] if not args.listen else
                               [e.replace("0.0.0.0", "127.0.0.1") for e in args.listen])
    if args.no_router and not args.connect:
        raise ValueError("--no-router needs --connect")
    if args.no_signing and (args.signing or args.signing_keys is not None):
        raise ValueError("--no-signing contradicts --signing / --signing-keys")
    plan = decide(no_signing=args.no_signing, secure=args.secure, no_secure=args.no_secure,
                  endpoints=list(listen) + list(connect))
    log_warnings(plan)
    msec = None
    if plan.mesh_secure:
        args.listen, args.connect = [to_tls(e) for e in args.listen], [to_tls(e) for e in args.connect]

        if args.no_router:
            raise ValueError("--secure (the default for a non-loopback mesh; --no-secure keeps it open) makes the "
                             "embedded router's credentials: it cannot be used with --no-router")
        listen = args.listen or [tls_endpoint(port)]
        connect = args.connect or ([tls_endpoint(port)] if not args.listen else
                                   [e.replace("0.0.0.0", "127.0.0.1") for e in args.listen])
        hosts = ["localhost", "127.0.0.1"] + [e.split("/", 1)[1].rsplit(":", 1)[0] for e in listen + connect]
        msec = write_mission_security(run_dir / "security", mission, scn.uav_ids,
                                      router_hosts=list(dict.fromkeys(h for h in hosts if h != "0.0.0.0")))
    session = open_session("client", connect=connect) if args.no_router else \
        open_session("router", listen=listen, security=msec.router if msec else None)
    node = MeshNode(keys, session)
    presence = PresenceTracker(keys, session)
    node.declare_alive("launcher", 1)
    done_box = {}
    import threading

    done_cond = threading.Condition()

    def on_done(msg, key):
        with done_cond:
            done_box.setdefault(msg.cycle, set()).add((msg.role, msg.sender_id))
            done_cond.notify_all()

    node.subscribe(keys.all_done, on_done)

    env = dict(os.environ, MAVLINK20="1", JSBSIM_DEBUG="0", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    py = sys.executable
    common = ["--scenario", str(args.scenario), *overrides, "--mission", mission, "--clock", args.clock, "--run-dir", str(run_dir),
              "--parent-pid", str(os.getpid())] + sum((["--connect", c] for c in connect), [])
    procs = Processes()
    key_dir = None
    lockstep_key = None
    if plan.signing:

        key_dir = args.signing_keys
        if key_dir is None:
            key_dir = run_dir / "keys"
            write_keys(key_dir, len(scn.uavs), overwrite=True)
        for i in range(len(scn.uavs)):   # fail before starting anything on a missing/bad key
            load_key(key_path(key_dir, i))
        if plan.lockstep_auth and args.clock == "lockstep":
            lockstep_key = write_lockstep_key(run_dir / "keys")
    steps_per_cycle = int(round(scn.dt_s * SITL_RATE_HZ))

    pairs = free_udp_pairs(len(scn.uavs))
    for i, u in enumerate(scn.uavs):
        p = pairs[i]
        sitl = [py, "-m", "sitl.autopilot", "--instance", str(i), "--port", str(p), "--lockstep-port", str(p + 1),
                "--clock", args.clock, "--model", "jsbsim", "--position", *map(str, u.start_enu_m),
                "--heading-deg", str(_heading_deg(u.start_vel_enu_mps)),
                "--airspeed", str(float(np.linalg.norm(u.start_vel_enu_mps))), "--armed", "--mode", "GUIDED",
                "--seed", str(scn.seed + i), "--idle-timeout", "120", "--parent-pid", str(os.getpid())]
        sitl += sum((["--param", s] for s in STREAMS), [])
        if scn.failsafe.guided_timeout_s is not None:    # issue 8: the autopilot's guided timeout
            sitl += ["--param", f"GUID_TIMEOUT={scn.failsafe.guided_timeout_s:g}"]
        sitl += ["--stats-file", str(run_dir / "logs" / f"sitl{u.uav_id}.json")]
        if key_dir is not None:
            sitl += ["--signing-key", str(key_path(key_dir, i))]
        if lockstep_key is not None:
            sitl += ["--lockstep-key", str(lockstep_key)]
        procs.children.append(Child(f"sitl{u.uav_id}", sitl, run_dir / "logs" / f"sitl{u.uav_id}.log", "sitl",
                                    u.uav_id))
        # lockstep: the companion with the SITL's step clock plugged in (sitl.lockstep_companion)
        shell = ["sitl.lockstep_companion", "--lockstep-port", str(p + 1)] if args.clock == "lockstep" else \
            ["companion.companion_proc"]
        if lockstep_key is not None:
            shell += ["--lockstep-key", str(lockstep_key)]
        comp = [py, "-m", *shell, "--uav-id", str(u.uav_id), "--mavlink", f"udpout:127.0.0.1:{p}",
                "--target-system", str(1 + i)] + common
        if key_dir is not None:
            comp += ["--signing-key", str(key_path(key_dir, i))]
        if msec is not None:
            comp += ["--mesh-security", str(msec.files[f"uav{u.uav_id}"])]
        procs.children.append(Child(f"companion{u.uav_id}", comp, run_dir / "logs" / f"companion{u.uav_id}.log",
                                    "companion", u.uav_id))
    sec_arg = (lambda name: ["--mesh-security", str(msec.files[name])]) if msec is not None else (lambda name: [])
    procs.children.append(Child("world", [py, "-m", "sitl.world"] + common + sec_arg("world"),
                                run_dir / "logs" / "world.log", "world"))
    procs.children.append(Child("muav", [py, "-m", "companion.muav"] + common + sec_arg("muav"),
                                run_dir / "logs" / "muav.log", "muav"))
    if args.netns_prefix:
        for c in procs.children:
            host = c.role if c.role in ("world", "muav") else f"uav{c.uav_id}"
            c.cmd = ["ip", "netns", "exec", f"{args.netns_prefix}{host}"] + c.cmd

    if args.attach:
        procs.children = []
        print(f"attach: mission {mission!r}, router {listen}, waiting for companions {list(scn.uav_ids)}, world, MUAV",
              file=sys.stderr)
    stopping = {"flag": False}

    def _sig(signum, frame):
        stopping["flag"] = True

    old = {s: signal.signal(s, _sig) for s in (signal.SIGINT, signal.SIGTERM)}
    atexit.register(procs.stop_all)
    kill_uid, kill_t = None, None
    if args.kill_companion:
        a, _, b = args.kill_companion.partition("@")
        kill_uid, kill_t = int(a), float(b)
    t_wall0 = time.perf_counter()
    info: dict = {"run_dir": str(run_dir), "scenario": scn.name, "clock": args.clock, "uavs": len(scn.uavs),
                  "duration_s": scn.duration_s, "seed": scn.seed, "mission": mission, "router": listen,
                  "secure": msec is not None, "signing": key_dir is not None,
                  "lockstep_auth": lockstep_key is not None}
    lost: set[int] = set()
    status = "ok"
    try:
        # the slow starters first (imports take seconds), the autopilots when the MUAV and the world
        # are up: in real time the aircraft then fly on their own for as short as possible
        for c in procs.children:
            if c.role != "sitl":
                c.start(env)
        end = time.monotonic() + (3600.0 if args.attach else 120.0)
        while not (presence.present("world") and presence.present("muav")):
            _check_children(procs, lost, args, scn, presence=None)
            if stopping["flag"]:
                raise KeyboardInterrupt
            if time.monotonic() > end:
                raise MissionFailed("world / MUAV did not come up within 120 s")
            time.sleep(0.05)
        for c in procs.children:
            if c.role == "sitl":
                c.start(env)
        # everyone present
        want = [("companion", scn.uav_ids), ("world", [1]), ("muav", [1])]
        end = time.monotonic() + (3600.0 if args.attach else 120.0)
        while not all(set(ids) <= set(presence.present(r)) for r, ids in want):
            _check_children(procs, lost, args, scn, presence=None)
            if stopping["flag"]:
                raise KeyboardInterrupt
            if time.monotonic() > end:
                raise MissionFailed("processes did not come up within 120 s")
            time.sleep(0.05)
        info["startup_s"] = time.perf_counter() - t_wall0
        n = scn.n_steps
        bar = None
        if not args.quiet:
            from tqdm import tqdm
            bar = tqdm(total=n, desc=f"mission {scn.name} ({len(scn.uavs)} UAVs, {args.clock})", unit="cycle")
        t_fly0 = time.perf_counter()
        late = 0
        kill_info = None
        next_check = 0.0
        for k in range(n):
            t = k * scn.dt_s
            if kill_uid is not None and kill_info is None and t >= kill_t:
                ch = next(c for c in procs.children if c.role == "companion" and c.uav_id == kill_uid)
                ch.signal(signal.SIGKILL)
                kill_info = {"uav_id": kill_uid, "time_s": t, "wall_monotonic": time.monotonic()}
            if args.clock == "realtime":
                delay = t_fly0 + t - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -scn.dt_s:
                    late += 1
            node.publish(keys.tick, codec.TickMsg(k, t, steps_per_cycle))
            deadline = time.monotonic() + (LAUNCHER_DONE_WAIT_S if args.clock == "lockstep" else 0.9 * scn.dt_s)
            while True:
                if stopping["flag"]:
                    raise KeyboardInterrupt
                now = time.monotonic()
                if now > next_check:
                    _check_children(procs, lost, args, scn, presence)
                    next_check = now + 0.2
                expected = {("world", 1), ("muav", 1)} | {("companion", u) for u in presence.present("companion")
                                                          if u in scn.uav_ids}
                with done_cond:
                    if expected <= done_box.get(k, set()):
                        break
                    if now > deadline:
                        if args.clock == "realtime":
                            late += 1
                            break
                        missing = sorted(expected - done_box.get(k, set()))
                        raise MissionFailed(f"cycle {k} (t={t:.2f} s): no DONE from {missing_dones(keys, missing)} "
                                            f"within {LAUNCHER_DONE_WAIT_S:g} s")
                    done_cond.wait(0.05)
            done_box.pop(k - 2, None)
            if bar is not None:
                bar.update(1)
                if k % 50 == 0:
                    bar.set_postfix(uavs=len(presence.present("companion")), lost=len(lost))
        if bar is not None:
            bar.close()
        if args.clock == "realtime":        # the last cycle lasts dt too
            delay = t_fly0 + n * scn.dt_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        info["fly_wall_s"] = time.perf_counter() - t_fly0
        info["real_time_factor"] = scn.duration_s / info["fly_wall_s"]
        info["late_cycles"] = late
        info["kill"] = kill_info
        node.publish(keys.tick, codec.TickMsg(n, n * scn.dt_s, 0))     # stop: everyone writes its record
        end = time.monotonic() + 30.0
        for c in procs.children:
            if c.role in ("world", "muav", "companion") and c.proc is not None:
                try:
                    c.proc.wait(max(end - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    pass
    except KeyboardInterrupt:
        status = "interrupted"
    except MissionFailed as exc:
        status = f"failed: {exc}"
    finally:
        procs.stop_all()
        for s, h in old.items():
            signal.signal(s, h)
        presence_events = [(e[1], e[2], e[3], e[0]) for e in presence.events]
        presence.close()
        node.close()
    info["launcher_mesh"] = node.counter.as_dict()      # DONE messages received / dropped (input validation)
    info["status"] = status
    info["lost_uavs"] = sorted(lost)
    info["presence_events"] = presence_events
    info["wall_s"] = time.perf_counter() - t_wall0
    from sitl.mission.mesh_record import write_run

    summary = write_run(run_dir, scn, info, plots=not args.no_plots)
    return summary


def _check_children(procs: Processes, lost: set, args, scn, presence) -> None:
    for c in procs.children:
        if c.proc is None or c.proc.poll() is None:
            continue
        if c.role in ("world", "muav") or presence is None:     # presence None: start-up, every exit fails
            raise MissionFailed(f"{c.name} exited with {c.proc.returncode}:\n{c.tail()}")
        if c.uav_id in lost:
            continue
        lost.add(c.uav_id)
        if args.stop_on_uav_loss:
            raise MissionFailed(f"{c.name} exited with {c.proc.returncode}:\n{c.tail()}")
        for o in procs.children:            # a UAV is its autopilot + companion: take both down
            if o.uav_id == c.uav_id and o.role in ("sitl", "companion"):
                o.signal(signal.SIGKILL)
        if len(lost) >= len(scn.uavs):
            raise MissionFailed("every UAV is lost")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "run":
        argv = argv[1:]
    summary = run(argv)
    print(json.dumps({k: summary[k] for k in ("status", "run_dir", "collision", "following_error_mean_m",
                                              "real_time_factor") if k in summary}, indent=1))
    return 0 if summary.get("status") == "ok" else 1


if __name__ == "__main__":
    sys.exit(main())
