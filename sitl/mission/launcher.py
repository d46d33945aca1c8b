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

Stops cleanly on Ctrl-C / SIGTERM or when the world, the MUAV or the launcher's clock fails:
every child runs in its own process group and gets SIGTERM, then :data:`STOP_GRACE_S` to save
its record, log and tlog, then SIGKILL; children also die with the launcher
(``PR_SET_PDEATHSIG`` + the ``--parent-pid`` watchdog). A child that fails is reported at once
with the last line of its output. A lost companion or autopilot is a lost UAV: the MUAV
reallocates the VFTs and the mission goes on (``--stop-on-uav-loss`` to stop instead).
``skyweave mission merge RUN`` re-merges a run folder afterwards (:mod:`sitl.mission.run_folder`).

Run folder (``--out``, default ``out/mission/<scenario>-<UTC time>``; an existing non-empty one
is refused unless ``--overwrite``)::

    mission.npz / mission.json   the mission record (see :func:`load_run`)
    summary.json                 status, parts (complete / partial / missing), collision, following error, ...
    launch.json                  the scenario arguments of the run (for ``mission merge``)
    world/muav/uav<id>.*         the process records (:mod:`companion.recorder`: chunks while flying)
    uav<id>.tlog                 per-UAV MAVLink telemetry (mavlogdump.py readable)
    plots/*.png                  3-D trajectories, following error, obstacle error / eps_P, distances
    logs/*.log                   every process's output
"""

from __future__ import annotations

import argparse
import atexit
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion import seeds
from companion.constants import PHYSICS_RATE_HZ
from companion.geodetic import enu_to_geodetic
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
from companion.envelope import load_envelope
from companion.pipeline.track import MIN_REPORTS
from companion.mesh.lockstep import LAUNCHER_DONE_WAIT_S, missing_dones
from companion.recorder import DEFAULT_CHUNK_ROWS, DiskFull, atomic_write_text
from companion.signing import key_path, load_key, write_keys
from companion.usage import UsageError, UsageParser, add_log_level_arg, guarded, setup_logging
from sitl.client import free_udp_pairs
from sitl.environment_args import environment_argv
from sitl.mission.security_defaults import decide, log_warnings, to_tls, write_lockstep_key
from sitl.mission.mesh_record import write_run
from sitl.mission.preflight import preflight
from sitl.mission.run_folder import (
    RunFolderError,
    merge_main,
    prepare_run_dir,
    release_space,
    reserve_space,
    write_launch,
)
from sitl.mission.status import exit_code

log = logging.getLogger("skyweave.mission")

REPO_ROOT = Path(__file__).resolve().parents[2]
SITL_RATE_HZ: float = PHYSICS_RATE_HZ
#: Stop: wall seconds each child has, after SIGTERM, to save its record, log and tlog before SIGKILL
#: (a child's own loop is interrupted after companion.constants.PROCESS_STOP_GRACE_S).
STOP_GRACE_S: float = 15.0
#: A child's failure is blamed on a full disk when less than this is free in the run folder, bytes.
LOW_DISK_BYTES: int = 1 << 20
STREAMS = ["SR_LOCAL_POS=10", "SR_ATTITUDE=10", "SR_GLOBAL_POS=0", "SR_VFR_HUD=0", "SR_GPS_RAW=0", "SR_SYS_STATUS=0",
           "SR_SYSTEM_TIME=0"]


#: default radius of the per-autopilot EKF origins about the mission origin (m; issue 12: each
#: aircraft has its own EKF origin, the formation is flown in the mission's geodetic frame)
EKF_ORIGIN_SPREAD_M: float = 250.0


#: Bound on the one-off compile of the companion's numba kernels (companion.jit_warm; cold: 13-60 s).
JIT_WARM_TIMEOUT_S: float = 300.0


def warm_compiled(py: str) -> None:
    """``python -m companion.jit_warm`` once, before the mission's processes start (a cold numba cache
    would otherwise compile inside a lockstep cycle, in every companion at once); a failure is
    logged and the mission goes on (each process then compiles on its first call)."""
    try:
        out = subprocess.run([py, "-m", "companion.jit_warm"], capture_output=True, text=True,
                             timeout=JIT_WARM_TIMEOUT_S, env=dict(os.environ))
    except (OSError, subprocess.TimeoutExpired) as e:
        log.warning("compiled kernels not warmed (%s): the first detection / fix compiles them", e)
        return
    if out.returncode != 0:
        log.warning("compiled kernels not warmed (exit %d): %s", out.returncode, out.stderr.strip()[-300:])
    else:
        log.debug("%s", out.stderr.strip())


def ekf_origins(scn, spread_m: float) -> list[tuple[float, float, float]]:
    """Each UAV's EKF origin (lat deg, lon deg, alt m AMSL): on the ring of radius ``spread_m`` (m)
    about the scenario origin, at evenly spaced bearings with a seeded phase, shuffled over the
    UAVs, +-10 m in altitude; deterministic from the scenario seed. The largest pairwise distance is
    ``2 * spread_m`` for an even number of UAVs and ``2 * spread_m * sin(pi * floor(N/2) / N)``
    (>= 0.95 of it for N >= 5) for an odd one, so ``--ekf-origin-spread 250`` puts origins 500 m
    apart (issue 12: "EKF origins up to 500 m apart"); a disc draw left the largest pair near 400 m."""
    o = scn.origin
    rng = seeds.stream(scn.seed, "ekf_origin")
    n = len(scn.uavs)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    order = rng.permutation(n)
    out = []
    for i in range(n):
        a = phase + 2.0 * math.pi * float(order[i]) / max(n, 1)
        dz = rng.uniform(-10.0, 10.0) if spread_m > 0 else 0.0
        lat, lon, alt = enu_to_geodetic(np.array([spread_m * math.sin(a), spread_m * math.cos(a), dz]), o)
        out.append((float(lat), float(lon), float(alt)))
    return out


def gcs_address(spec: str, i: int) -> str:
    """``udpout:HOST:PORT`` -> ``HOST:PORT+10*i`` for UAV i (ValueError ``--gcs: ...``)."""
    head, _, rest = spec.partition(":")
    host, _, port = rest.rpartition(":")
    if head != "udpout" or not host or not port.isdigit() or not 0 < int(port) + 10 * i < 65536:
        raise ValueError(f"--gcs: expected udpout:HOST:PORT, got {spec!r}")
    return f"{host}:{int(port) + 10 * i}"


class MissionFailed(RuntimeError):
    """The mission stopped; ``child``: ``{name, returncode, reason, when}`` when a child failed."""

    def __init__(self, msg: str, child: dict | None = None) -> None:
        super().__init__(msg)
        self.child = child


class UavLostStop(MissionFailed):
    """``--stop-on-uav-loss``: a UAV was lost and the mission stopped (status ``uav-lost``)."""


@dataclass
class Child:
    name: str
    cmd: list[str]
    log: Path
    role: str
    uav_id: int = 0
    proc: subprocess.Popen | None = None
    _fh: object = None
    #: ``--companion-python``: the companion runs from its own installation (no PYTHONPATH, not in the
    #: checkout's folder), as on a companion computer
    own_install: bool = False

    def start(self, env) -> None:
        self._fh = open(self.log, "wb")
        cwd = str(REPO_ROOT)
        if self.own_install:
            env = {k: v for k, v in env.items() if k != "PYTHONPATH"}
            cwd = str(self.log.parent)
        self.proc = subprocess.Popen(self.cmd, cwd=cwd, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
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

    def reason(self) -> str:
        """The last non-empty line of the child's output (its one-line ``error: ...`` cause)."""
        lines = [ln.strip() for ln in self.tail(4000).splitlines() if ln.strip()]
        return lines[-1] if lines else "(no output)"


@dataclass
class Processes:
    children: list[Child] = field(default_factory=list)

    def stop_all(self, grace_s: float = STOP_GRACE_S) -> dict:
        """SIGTERM every child, give them ``grace_s`` together to save, SIGKILL the rest. Returns
        ``{"grace_s", "killed": [names that had to be killed], "exit_codes": {name: code}}``."""
        for c in self.children:
            c.signal(signal.SIGTERM)
        end = time.monotonic() + grace_s
        killed = []
        for c in self.children:
            if c.proc is None:
                continue
            try:
                c.proc.wait(max(end - time.monotonic(), 0.05))
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
                killed.append(c.name)
                try:
                    c.proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    pass
            if c._fh is not None:
                c._fh.close()
                c._fh = None
        return {"grace_s": grace_s, "killed": killed,
                "exit_codes": {c.name: c.proc.returncode for c in self.children if c.proc is not None}}


def build_parser() -> argparse.ArgumentParser:
    ap = UsageParser(prog="skyweave mission run", description=__doc__.split("\n\n")[0],
                     epilog="exit status: 0 ok, 1 failed, 2 usage error, 3 collision, 4 uav-lost, 5 ground-impact, 6 degraded, "
                            "130 interrupted (docs/mission.md)")
    ap.add_argument("scenario", nargs="?", default="fixedwing",
                    help="scenario name (companion/scenarios/*.toml) or TOML path (default %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="run folder (default out/mission/<scenario>-<time>)")
    ap.add_argument("--overwrite", action="store_true",
                    help="reuse an existing --out folder: remove the previous run's files first")
    ap.add_argument("--record-chunk", type=int, default=DEFAULT_CHUNK_ROWS, metavar="N",
                    help="each process writes its record in chunks of N cycles (default %(default)s)")
    ap.add_argument("--kill", action="append", default=[], metavar="NAME@T",
                    help="test: SIGKILL the child NAME (world, muav, sitl<id>, companion<id>) at mission time T s")
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--model", choices=("jsbsim", "kinematic"), default="jsbsim",
                    help="the autopilots' flight model: JSBSim (default) or the kinematic test stand-in "
                         "(sitl.fake_vehicle: fast, deterministic; not the aircraft)")
    ap.add_argument("--duration", type=float, default=None, help="fly only this many seconds of the scenario")
    ap.add_argument("--dt", type=float, default=None, help="override the guidance period dt_s (s)")
    ap.add_argument("--uavs", type=int, default=None, help="fly the first N UAVs of the scenario (more: copies further back)")
    ap.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    ap.add_argument("--follower", choices=("policy", "deadbeat", "pd"), default=None,
                    help="override the scenario's path follower: the AWPF policy or the analytic law "
                         "(u_ie(t+L) - u)/L (fixedwing default) or the tuned PD (companion/guidance/pd_follower.py)")
    ap.add_argument("--labels", choices=("truth-index", "label-free"), default=None,
                    help="override the scenario's [sensing] labels: label-free = every reflector in one echo, "
                         "CFAR detections, the MUAV's label-free tracker (issue 14, docs/tracking.md)")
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
    ap.add_argument("--allow-unobservable", action="store_true",
                    help=f"fly fewer than {MIN_REPORTS} UAVs although the scenario has obstacles (fusion cannot "
                         "fix them: they are never tracked or avoided); default: refused")
    add_log_level_arg(ap)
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
    ap.add_argument("--dialect", choices=("ardupilot", "px4"), default="ardupilot",
                    help="autopilot dialect: px4 runs the SITL with PX4's documented offboard rules EMULATED "
                         "(not PX4) and the companions with --autopilot px4")
    ap.add_argument("--ekf-origin-spread", type=float, default=EKF_ORIGIN_SPREAD_M, metavar="M",
                    help="each SITL autopilot's EKF origin within this radius (m) of the mission origin, "
                         "deterministic from the seed; 0: all at the mission origin (default %(default)s)")
    ap.add_argument("--gcs", default=None, metavar="udpout:HOST:PORT",
                    help="also stream UAV i to a ground station at HOST:PORT+10*i (e.g. udpout:127.0.0.1:14550)")
    ap.add_argument("--companion-python", type=Path, default=None, metavar="PYTHON",
                    help="run the companions with this interpreter, from its own installation of skyweave "
                         "(no PYTHONPATH, not from this checkout), e.g. a torch-free venv's bin/python")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def _heading_deg(vel) -> float:
    v = np.asarray(vel, dtype=np.float64)
    return math.degrees(math.atan2(v[0], v[1])) % 360.0     # from north, clockwise


def run(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    scn = prepare_scenario(args)
    for warning in preflight(scn, load_envelope(), allow_unobservable=args.allow_unobservable):
        log.warning(warning)
    kill_uid, kill_t = _kill_spec(args.kill_companion, scn)
    if args.no_router and not args.connect:
        raise UsageError("--no-router", "needs --connect ENDPOINT")
    if args.secure and args.no_router:
        raise UsageError("--secure", "makes the embedded router's credentials: it cannot be used with --no-router")
    if args.no_signing and (args.signing or args.signing_keys is not None):
        raise UsageError("--no-signing", "contradicts --signing / --signing-keys")
    if args.secure and args.no_secure:
        raise UsageError("--no-secure", "contradicts --secure")
    if args.gcs:
        try:
            gcs_address(args.gcs, len(scn.uavs) - 1)        # "--gcs: ..." before anything starts
        except ValueError as exc:
            raise UsageError("--gcs", str(exc).split(": ", 1)[-1]) from None
    if not (math.isfinite(args.ekf_origin_spread) and 0.0 <= args.ekf_origin_spread <= 5000.0):
        raise UsageError("--ekf-origin-spread", f"must be 0..5000 m, got {args.ekf_origin_spread}")
    if args.companion_python is not None and not os.access(args.companion_python, os.X_OK):
        raise UsageError("--companion-python", f"not an executable: {args.companion_python}")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    run_dir = Path(args.out) if args.out else REPO_ROOT / "out" / "mission" / f"{scn.name}-{stamp}"
    if args.companion_python is not None:
        run_dir = run_dir.resolve()         # the companions run in another folder
    if args.record_chunk < 1:
        raise RunFolderError("--record-chunk", f"{args.record_chunk} must be >= 1")
    prepare_run_dir(run_dir, args.overwrite)
    (run_dir / "logs").mkdir(exist_ok=True)
    overrides = []
    for flag, v in (("--seed", args.seed), ("--duration", args.duration), ("--uavs", args.uavs), ("--dt", args.dt),
                    ("--follower", args.follower), ("--labels", args.labels)):
        if v is not None:
            overrides += [flag, str(v)]
    mission = args.mission or f"r{os.getpid()}"
    write_launch(run_dir, args, {"clock": args.clock, "mission": mission, "launcher_pid": os.getpid(),
                                 "model": args.model, "record_chunk": args.record_chunk})
    reserve = reserve_space(run_dir)        # freed before the summary: a full disk still gets one
    keys = Keys(mission)
    port = args.port or free_tcp_port()
    listen = args.listen or [router_endpoint(port)]
    connect = args.connect or ([router_endpoint(port)] if not args.listen else
                               [e.replace("0.0.0.0", "127.0.0.1") for e in args.listen])
    plan = decide(no_signing=args.no_signing, secure=args.secure, no_secure=args.no_secure,
                  endpoints=list(listen) + list(connect))
    log_warnings(plan)
    msec = None
    if plan.mesh_secure:
        args.listen, args.connect = [to_tls(e) for e in args.listen], [to_tls(e) for e in args.connect]

        if args.no_router:
            raise UsageError("--connect", "not loopback, so --secure is on (--no-secure keeps it open), and "
                             "--secure cannot be used with --no-router")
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
    scn_arg = str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else str(args.scenario)
    common = ["--scenario", scn_arg, *overrides, "--mission", mission, "--clock", args.clock, "--run-dir", str(run_dir),
              "--parent-pid", str(os.getpid()), "--log-level", args.log_level,
              "--record-chunk", str(args.record_chunk)] + sum((["--connect", c] for c in connect), [])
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

    if scn.sensing.labels == "label-free" or scn.sensing.fusion_model == "absolute":
        warm_compiled(py)
    pairs = free_udp_pairs(len(scn.uavs))
    origins = ekf_origins(scn, args.ekf_origin_spread)
    geo = lambda g: ",".join(f"{v:.9f}" if j < 2 else f"{v:.3f}" for j, v in enumerate(g))  # noqa: E731
    endpoints = []
    for i, u in enumerate(scn.uavs):
        p = pairs[i]
        sitl = [py, "-m", "sitl.autopilot", "--instance", str(i), "--port", str(p), "--lockstep-port", str(p + 1),
                "--clock", args.clock, "--model", args.model, "--position", *map(str, u.start_enu_m),
                "--heading-deg", str(_heading_deg(u.start_vel_enu_mps)),
                "--airspeed", str(float(np.linalg.norm(u.start_vel_enu_mps))), "--armed", "--mode", "GUIDED",
                "--seed", str(seeds.child_seed(scn.seed, "sitl", u.uav_id)), "--idle-timeout", "120",
                "--parent-pid", str(os.getpid()), "--log-level", args.log_level]
        sitl += sum((["--param", s] for s in STREAMS), [])
        if scn.failsafe.guided_timeout_s is not None:    # issue 8: the autopilot's guided timeout
            sitl += ["--param", f"GUID_TIMEOUT={scn.failsafe.guided_timeout_s:g}"]
        sitl += environment_argv(scn.environment)        # issue 15: weather, navigation errors
        if scn.environment.has_navigation_error:         # the truth for the world (companion.sim_truth)
            sitl += ["--param", "SR_SIM_STATE=10"]
        if scn.environment.gps_common_fraction > 0.0:    # the formation's common GNSS error (sitl.navigation)
            sitl += ["--mission-seed", str(scn.seed)]
        sitl += ["--stats-file", str(run_dir / "logs" / f"sitl{u.uav_id}.json")]
        o = scn.origin
        sitl += ["--origin", geo((o.lat_deg, o.lon_deg, o.alt_m)), "--dialect", args.dialect]
        if args.ekf_origin_spread > 0:
            sitl += ["--ekf-origin", geo(origins[i])]
        ep = {"uav_id": u.uav_id, "sysid": 1 + i, "gcs_connect": f"udpout:127.0.0.1:{p}",
              "ekf_origin": list(origins[i]) if args.ekf_origin_spread > 0 else None}
        if args.gcs:
            sitl += ["--out", gcs_address(args.gcs, i)]
            ep["gcs_stream"] = gcs_address(args.gcs, i)
        endpoints.append(ep)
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
        comp = [str(args.companion_python or py), "-m", *shell, "--uav-id", str(u.uav_id), "--mavlink", f"udpout:127.0.0.1:{p}",
                "--target-system", str(1 + i), "--profile", "sitl", "--autopilot", args.dialect,
                "--engage", "mission-start"] + common
        if key_dir is not None:
            comp += ["--signing-key", str(key_path(key_dir, i))]
        if msec is not None:
            comp += ["--mesh-security", str(msec.files[f"uav{u.uav_id}"])]
        procs.children.append(Child(f"companion{u.uav_id}", comp, run_dir / "logs" / f"companion{u.uav_id}.log",
                                    "companion", u.uav_id, own_install=args.companion_python is not None))
    atomic_write_text(run_dir / "gcs.json", json.dumps(endpoints, indent=1))   # a reader never sees it half-written
    for ep in endpoints:        # what a MAVProxy / QGC user connects to (issue 12 item 6)
        if not args.quiet:
            log.info("UAV %d (sysid %d): GCS endpoint %s%s", ep["uav_id"], ep["sysid"], ep["gcs_connect"],
                     f", streamed to {ep['gcs_stream']}" if "gcs_stream" in ep else "")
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
        log.info("attach: mission %r, router %s, waiting for companions %s, world, MUAV", mission, listen,
                 list(scn.uav_ids))
    stopping = {"flag": False}

    def _sig(signum, frame):
        stopping["flag"] = True

    old = {s: signal.signal(s, _sig) for s in (signal.SIGINT, signal.SIGTERM)}
    atexit.register(procs.stop_all)
    kills = []                          # --kill NAME@T: [(T, child)]
    for item in args.kill:
        nm, _, tt = item.partition("@")
        ch = next((c for c in procs.children if c.name == nm), None)
        if ch is None or not tt:
            raise RunFolderError("--kill", f"{item!r}: NAME@T with NAME one of {[c.name for c in procs.children]}")
        kills.append((float(tt), ch))
    kill_log: list[dict] = []
    t_wall0 = time.perf_counter()
    info: dict = {"run_dir": str(run_dir), "scenario": scn.name, "clock": args.clock, "model": args.model,
                  "uavs": len(scn.uavs), "duration_s": scn.duration_s, "seed": scn.seed, "mission": mission, "router": listen,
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
            for kt, ch in kills:
                if t >= kt and not any(e["name"] == ch.name for e in kill_log):
                    ch.signal(signal.SIGKILL)
                    kill_log.append({"name": ch.name, "time_s": t, "cycle": k})
                    info["kills"] = kill_log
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
    except UavLostStop as exc:
        status = "uav-lost"
        log.warning("--stop-on-uav-loss: %s", exc)
    except MissionFailed as exc:
        status = f"failed: {exc}"
        if exc.child is not None:
            info["failed_child"] = exc.child
    finally:
        info["stop"] = procs.stop_all()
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
    release_space(reserve)
    summary = write_run(run_dir, scn, info, plots=not args.no_plots)
    return summary


def _child_failed(c: Child, when: str) -> MissionFailed:
    """The failure of child ``c``: its name, exit status and the last line of its output (reported at
    once: the launcher polls its children every 0.05 s at start-up and 0.2 s in flight)."""
    try:
        latency = time.time() - c.log.stat().st_mtime    # since the child's last output (its error line)
    except OSError:
        latency = None
    rc = c.proc.returncode
    reason = f"killed by {signal.Signals(-rc).name}" if rc < 0 and -rc in signal.valid_signals() else c.reason()
    free = free_bytes(c.log.parent)
    if free is not None and free < LOW_DISK_BYTES:      # row 6: the child could not even log why
        reason = f"{reason} (the run folder's file system is full: {free} bytes free)"
    info = {"name": c.name, "returncode": c.proc.returncode, "reason": reason, "when": when,
            "detect_latency_s": latency}
    return MissionFailed(f"{c.name} exited with {c.proc.returncode} {when}: {reason}", child=info)


def free_bytes(path: Path) -> int | None:
    """Bytes free to an unprivileged writer on ``path``'s file system (None: unknown)."""
    try:
        st = os.statvfs(path)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


def _check_children(procs: Processes, lost: set, args, scn, presence) -> None:
    for c in procs.children:
        if c.proc is None or c.proc.poll() is None:
            continue
        if c.role in ("world", "muav") or presence is None:     # presence None: start-up, every exit fails
            raise _child_failed(c, "at start-up" if presence is None else "in flight")
        if c.uav_id in lost:
            continue
        lost.add(c.uav_id)
        if args.stop_on_uav_loss:
            f = _child_failed(c, "in flight")
            raise UavLostStop(str(f), child=f.child)
        for o in procs.children:            # a UAV is its autopilot + companion: take both down
            if o.uav_id == c.uav_id and o.role in ("sitl", "companion"):
                o.signal(signal.SIGKILL)
        if len(lost) >= len(scn.uavs):
            last = _child_failed(c, "in flight")
            raise MissionFailed(f"every UAV is lost (last: {last})", child=last.child)


def _kill_spec(text: str | None, scn) -> tuple[int | None, float | None]:
    """``--kill-companion UID@T`` -> ``(UID, T)`` (a UAV of the scenario, 0 <= T s)."""
    if not text:
        return None, None
    a, _, b = text.partition("@")
    try:
        uid, t = int(a), float(b)
    except ValueError:
        raise UsageError("--kill-companion", f"expected UID@T (e.g. 3@4.5), got {text!r}") from None
    if uid not in scn.uav_ids or not (math.isfinite(t) and t >= 0.0):
        raise UsageError("--kill-companion", f"UID must be one of {list(scn.uav_ids)} and T >= 0 s, got {text!r}")
    return uid, t


def main(argv: list[str] | None = None) -> int:
    """``skyweave mission run``: prints the summary's headline (JSON) on stdout; the exit status is
    :func:`sitl.mission.status.exit_code` of its status (a usage error: one line on stderr, 2)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "merge":
        return merge_main(argv[1:])
    if argv and argv[0] == "run":
        argv = argv[1:]

    def body() -> int:
        try:
            summary = run(argv)
        except RunFolderError as exc:
            raise UsageError(exc.field, exc.problem) from None
        except DiskFull as exc:     # the summary could not be written: the folder keeps the last valid one
            raise UsageError("--out", str(exc)) from None
        return _report(summary)

    return guarded(body)


def _report(summary: dict) -> int:
    for w in summary.get("warnings") or ():        # issue 13 item 2: never ok silently
        log.warning("mission: %s", w)
    sys.stdout.write(json.dumps({k: summary[k] for k in ("status", "run_dir", "collision", "following_error_mean_m",
                                                         "real_time_factor") if k in summary}, indent=1) + "\n")
    return exit_code(summary.get("status"))


if __name__ == "__main__":
    sys.exit(main())
