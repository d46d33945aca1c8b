"""The SITL autopilot process: one per UAV (``skyweave sitl --instance I ...``).

A thin shell: UDP sockets, a clock, a :class:`FlightModel` (JSBSim by default)
and the pure :class:`sitl.mavlink_surface.AutopilotSurface`. Port scheme
(docs/autopilot.md)::

    MAVLink UDP   127.0.0.1:  base_port + 10*I      (bind; answers every sender)
    lockstep UDP  127.0.0.1:  base_port + 10*I + 1  (--clock lockstep only)
    sysid         1 + I

with ``base_port`` 5760. ``--out HOST:PORT`` also streams to a fixed address
(e.g. ``--out 127.0.0.1:14550`` for a QGroundControl listening on its default).
Each peer has its own stream rates (its SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM / SR_*
changes only its own); answers go to the peer that asked, STATUSTEXT and PARAM_VALUE to all
(docs/sitl-autopilot.md).

Loop per physics step (dt = 1/rate): ``state -> surface.tick (timeouts, streams)
-> surface.nav_target -> flight.step``. MAVLink input is read between steps in
realtime mode and between grants in lockstep mode (see ``sitl/clock.py``).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import select
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Protocol

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("JSBSIM_DEBUG", "0")

from sitl import clock as lsclock  # noqa: E402
from sitl.mavlink_surface import (  # noqa: E402
    MODE_BY_NAME, NavTarget, SurfaceConfig, AutopilotSurface, VehicleState,
)
from sitl.fake_vehicle import KinematicFlight
from sitl.jsbsim_flight import JsbsimFlight
from companion.lifecycle import set_pdeathsig
from companion.signing import load_key, signing_timestamp
from companion.signing_state import SigningStateFile, state_path_for
from companion.usage import UsageError, UsageParser, add_log_level_arg, bounded_int, guarded, setup_logging
from sitl.rate_limit import SourceRateLimiter
from sitl.environment_args import add_environment_args, environment_from_args
from sitl.weather import environment_flight

#: Default base port: MAVLink UDP of instance I at BASE_PORT + 10*I, lockstep at +1.
BASE_PORT: int = 5760
#: Highest instance number: its MAVLink system id 1 + I must be <= 255.
MAX_INSTANCE: int = 254
PORTS_PER_INSTANCE: int = 10
#: Most peers (ground stations, companions) that get the telemetry of one autopilot.
MAX_PEERS: int = 8
#: Largest UDP payload when frames are batched (below a 1500-byte MTU).
MAX_BATCH_BYTES: int = 1400
#: Generation-0 threshold of the garbage collector in the process (default 700).
GC_THRESHOLD_GEN0: int = 100_000
#: Receive buffer asked for on the MAVLink socket (issue 13 item 7: a 5000-datagram burst of
#: small frames fits; the kernel caps it at net.core.rmem_max, stats() reports what it granted).
RCVBUF_BYTES: int = 4 << 20
#: Most datagrams handled per socket drain.
MAX_DRAIN: int = 5000
#: Wall-time budget of one drain of the MAVLink socket, s: the rest of a burst waits for the
#: next drain, so physics and telemetry keep their rate under a flood (realtime clock only).
DRAIN_BUDGET_S: float = 0.005
#: Per-source rate limit on the MAVLink socket: token bucket of RATE_LIMIT_BURST datagrams refilled
#: at RATE_LIMIT_DGRAMS_PER_S (wall time); datagrams over it are read and dropped undecoded (counted
#: in ``rx_rate_dropped``; realtime clock only). A companion sends a few datagrams per cycle, far below.
RATE_LIMIT_DGRAMS_PER_S: float = 500.0
RATE_LIMIT_BURST: float = 200.0
#: Most sources tracked by the rate limiter (oldest forgotten first).
RATE_LIMIT_MAX_SOURCES: int = 64
#: Largest UDP datagram read.
MAX_DATAGRAM: int = 65535
#: Largest datagram decoded, bytes (14 max-size signed MAVLink 2 frames of 280 bytes = 3920; MAVLink
#: senders, this SITL and the companion included, batch below a 1500-byte MTU). A bigger one is read
#: and dropped undecoded (``rx_oversize_dropped``): decoding 60 kB of random bytes took 25-55 ms,
#: which a 1 % share of such datagrams turned into 100-175 ms stalls of the loop (issue 13 fuzz).
MAX_DECODE_BYTES: int = 4096
#: Replies sent to every peer, not only to the one that asked.
BROADCAST_REPLIES: frozenset[str] = frozenset({"STATUSTEXT", "PARAM_VALUE"})


def instance_ports(instance: int, base_port: int = BASE_PORT) -> tuple[int, int]:
    """(MAVLink port, lockstep port) of instance ``instance``."""
    if instance < 0:
        raise ValueError(f"instance must be >= 0, got {instance}")
    p = base_port + PORTS_PER_INSTANCE * instance
    return p, p + 1


class FlightModel(Protocol):
    """What the autopilot needs from a flight model (physics + inner loops)."""

    dt_s: float

    def step(self, target: NavTarget) -> None:
        """Fly ``target`` for one physics step of ``dt_s``."""

    def state(self) -> VehicleState:
        """Current sensor view of the vehicle."""


class AutopilotProcess:
    """Runs a :class:`FlightModel` behind an :class:`AutopilotSurface` on UDP sockets."""

    def __init__(self, flight: FlightModel, surface: AutopilotSurface, *, mav_port: int,
                 lockstep_port: int | None = None, speed: float = 1.0, host: str = "127.0.0.1",
                 outs: list[tuple[str, int]] | None = None, idle_timeout_s: float = 600.0,
                 duration_s: float | None = None, batch: bool = True,
                 lockstep_key: bytes | None = None) -> None:
        self.batch = bool(batch)
        self.lockstep_key = lockstep_key
        self.flight = flight
        self.surface = surface
        surface.observe(flight.state())
        self.rate_hz = 1.0 / flight.dt_s
        r = round(self.rate_hz)
        self._int_rate = int(r) if abs(self.rate_hz - r) < 1e-9 else 0
        self.step_count = 0
        self.mav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:  # room for bursts between lockstep grants (the kernel caps it at rmem_max)
            self.mav_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError:
            pass
        #: receive buffer the kernel granted (Linux reports twice the usable size), bytes
        self.rcvbuf_bytes = self.mav_sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.mav_sock.bind((host, mav_port))
        self.mav_sock.setblocking(False)
        self.ls_sock = None
        self.tracker = lsclock.GrantTracker(monotonic=lockstep_key is not None)
        #: lockstep datagrams refused: tag missing/wrong (authenticated lockstep only)
        self.ls_unauth = 0
        #: per-source token buckets on the MAVLink socket (realtime clock only)
        self.rate_limiter = SourceRateLimiter(RATE_LIMIT_DGRAMS_PER_S, RATE_LIMIT_BURST, RATE_LIMIT_MAX_SOURCES)
        #: drains that stopped at DRAIN_BUDGET_S / MAX_DRAIN with datagrams possibly left
        self.drain_budget_hits = 0
        #: most datagrams decoded in one drain (the work between two physics steps)
        self.max_decoded_per_drain = 0
        #: most physics steps run in one go (realtime: a pause in steps = this - 1)
        self.max_steps_at_once = 0
        #: signing state file (timestamps persisted across restarts), set by main()
        self.signing_state: SigningStateFile | None = None
        if lockstep_port is not None:
            self.ls_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:   # a flood of forged grants is read and counted, not lost before the real one
                self.ls_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            except OSError:
                pass
            self.ls_sock.bind((host, lockstep_port))
            self.ls_sock.setblocking(False)
            self.clock = None
        else:
            self.clock = lsclock.RealtimeClock(flight.dt_s, speed)
        self.outs = list(outs or [])
        self.peers: dict[tuple[str, int], float] = {}
        #: peers that sent a correctly signed message (signing only; evicted last)
        self.signed_peers: set[tuple[str, int]] = set()
        self.idle_timeout_s = float(idle_timeout_s)
        self.duration_s = duration_s
        self.stop = False
        #: exit when the process that started us is gone (no orphans); set by --parent-pid
        self.parent_pid: int | None = None
        self.send_errors = 0
        self.sent = 0
        self.routed = 0          #: frames forwarded between links (issue 12 routing)
        #: MAVLink datagrams received / of those, the ones that yielded no decoded message (input
        #: validation accounting, scripts/fuzz_links.py: rx_dgrams == datagrams sent to us)
        self.rx_dgrams = 0
        self.rx_dgrams_no_msg = 0
        #: datagrams over MAX_DECODE_BYTES, dropped undecoded (also in rx_dgrams_no_msg)
        self.rx_oversize_dropped = 0
        self.wall_start = time.monotonic()
        self.last_grant_wall = self.wall_start
        self.exit_reason = "stopped"
        self.physics_wall_s = 0.0

    @property
    def now_us(self) -> int:
        """Simulated microseconds since boot (exact integer for integer rates)."""
        if self._int_rate:
            return self.step_count * 1_000_000 // self._int_rate
        return int(self.step_count * 1e6 / self.rate_hz)

    def close(self) -> None:
        self.mav_sock.close()
        if self.ls_sock is not None:
            self.ls_sock.close()

    # ------------------------------------------------------------------ io
    def _send(self, msgs: list, targets: list | None = None) -> None:
        """Pack ``msgs`` and send them to ``targets`` (default: every peer and --out address).

        Frames produced together (one tick's streams, a parameter list) share UDP
        datagrams of at most :data:`MAX_BATCH_BYTES` when ``batch`` is on, as
        ArduPilot's UDP links do; every MAVLink parser reads several frames per datagram.
        """
        if not msgs:
            return
        if targets is None:
            targets = list(self.peers) + [a for a in self.outs if a not in self.peers]
        if not targets:
            return
        mav, pack = self.surface.mav, self.surface.pack
        bufs = []
        for m in msgs:
            bufs.append(pack(m, mav))
            mav.seq = (mav.seq + 1) % 256
        if self.batch and len(bufs) > 1:
            grouped, cur = [], b""
            for b in bufs:
                if cur and len(cur) + len(b) > MAX_BATCH_BYTES:
                    grouped.append(cur)
                    cur = b""
                cur += b
            grouped.append(cur)
            bufs = grouped
        for buf in bufs:
            for addr in targets:
                try:
                    self.mav_sock.sendto(buf, addr)
                    self.sent += 1
                except OSError:
                    self.send_errors += 1

    def _drain_mavlink(self) -> None:
        """Handle the datagrams waiting on the MAVLink socket, at most MAX_DRAIN per call. Realtime
        clock: also at most DRAIN_BUDGET_S per call, so a flood cannot starve the physics loop (the
        rest waits for the next call), and a source over its rate limit is read and dropped undecoded
        (``rx_rate_dropped``). Lockstep: neither (physics waits for grants, so a flood slows the
        mission in wall time only, and every input sent before a grant applies to it, as
        sitl/clock.py promises; the 4 MiB buffer keeps what one drain leaves)."""
        limited = self.clock is not None      # realtime only: in lockstep every input before a grant
        t_end = time.monotonic() + DRAIN_BUDGET_S if limited else math.inf  # applies (deterministic)
        decoded = 0
        for i in range(MAX_DRAIN):
            if limited and i and time.monotonic() > t_end:
                self.drain_budget_hits += 1
                return
            try:
                data, addr = self.mav_sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on a UDP socket
                self.send_errors += 1
                continue
            if limited and not self.rate_limiter.admit(addr, time.monotonic()):
                continue
            if len(data) > MAX_DECODE_BYTES:
                self.rx_oversize_dropped += 1
                self.rx_dgrams += 1
                self.rx_dgrams_no_msg += 1
                continue
            decoded += 1
            if decoded > self.max_decoded_per_drain:
                self.max_decoded_per_drain = decoded
            before = self.surface.counters["rx_msgs"]
            sig = self.surface.decoder.sig_counters
            signed_before = sig["sig_ok"]
            replies = self.surface.handle_datagram(data, self.now_us, link=addr)
            self.rx_dgrams += 1
            if self.surface.counters["rx_msgs"] == before:
                self.rx_dgrams_no_msg += 1
            if self.surface.counters["rx_msgs"] > before:
                self.peers[addr] = time.monotonic()
                if sig["sig_ok"] > signed_before:
                    self.signed_peers.add(addr)
                if len(self.peers) > MAX_PEERS:
                    # with signing, unsigned peers (e.g. a flood of unsigned heartbeats) go first,
                    # so they cannot push the signed companion off the telemetry list
                    pool = [a for a in self.peers if a not in self.signed_peers] or list(self.peers)
                    oldest = min(pool, key=self.peers.get)
                    del self.peers[oldest]
                    self.signed_peers.discard(oldest)
                    self.surface.links.forget(oldest)
            self._send_replies(replies, addr)
            self._route(self.surface.take_routed(), addr)
        self.drain_budget_hits += 1

    def _route(self, frames: list[bytes], src) -> None:
        """Issue 12: forward routed frames (``MavlinkSurface._routed_elsewhere``) to every other
        peer and --out address, as ArduPilot routes between its links."""
        if not frames:
            return
        targets = [a for a in self.peers if a != src] + [a for a in self.outs if a not in self.peers and a != src]
        for buf in frames:
            for a in targets:
                try:
                    self.mav_sock.sendto(buf, a)
                    self.routed += 1
                except OSError:
                    self.send_errors += 1

    def _send_replies(self, replies: list, addr: tuple[str, int]) -> None:
        """Answers go to the link that asked (as ArduPilot answers on the requesting channel);
        STATUSTEXT and PARAM_VALUE go to everyone (every GCS shows them)."""
        if not replies:
            return
        mine = [m for m in replies if m.get_type() not in BROADCAST_REPLIES]
        everyone = [m for m in replies if m.get_type() in BROADCAST_REPLIES]
        if addr in self.peers:
            self._send(mine, [addr])
        self._send(everyone)

    def _send_tick(self, common: list, per_link: dict) -> None:
        """One tick's output: ``common`` to everyone, each link's streams to that link; the
        default link's to the --out addresses and the peers without a rate table of their own."""
        self._send(common)
        links = self.surface.links
        for link, msgs in per_link.items():
            if link is None:
                tg = [a for a in self.peers if a not in links] + [a for a in self.outs if a not in self.peers]
                self._send(msgs, tg)
            elif link in self.peers:
                self._send(msgs, [link])

    def run_steps(self, n: int) -> None:
        t0 = time.perf_counter()
        surface, flight = self.surface, self.flight
        state, tick, nav, step = flight.state, surface.tick_links, surface.nav_target, flight.step
        send = self._send_tick
        for _ in range(n):
            st = state()
            common, per_link = tick(self.now_us, st)
            if common or per_link:      # most steps nothing is due: no call (issue 16, per-step cost)
                send(common, per_link)
            step(nav(st))
            self.step_count += 1
        self.max_steps_at_once = max(self.max_steps_at_once, n)
        if self.signing_state is not None:
            self.signing_state.maybe_save(self.surface.signing_gate)
        self.physics_wall_s += time.perf_counter() - t0

    def _drain_lockstep(self) -> None:
        while True:
            try:
                data, addr = self.ls_sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            key = self.lockstep_key
            if key is not None and lsclock.verify(data, key) is None:
                self.ls_unauth += 1     # forged, unauthenticated (v1) or corrupted: never acted on
                continue
            msg = lsclock.decode(data, key)
            if not isinstance(msg, lsclock.Grant):
                self.surface.counters["ls_bad"] += 1
                continue
            n = self.tracker.accept(msg)
            if n is None:               # replayed old grant (authenticated lockstep): no step, no DONE
                continue
            if n:
                self._drain_mavlink()  # inputs sent before the grant apply to it
                self.run_steps(n)
            self.last_grant_wall = time.monotonic()
            try:
                self.ls_sock.sendto(lsclock.encode_done(msg.seq, self.step_count, self.now_us, key), addr)
            except OSError:
                pass

    # ------------------------------------------------------------------ loops
    def run(self) -> dict:
        """Run until SIGTERM/SIGINT, ``duration_s`` of sim time, or the lockstep idle timeout."""
        self.last_grant_wall = time.monotonic()
        socks = [self.mav_sock] + ([self.ls_sock] if self.ls_sock is not None else [])
        last_parent_check = time.monotonic()
        while not self.stop:
            if self.duration_s is not None and self.now_us >= self.duration_s * 1e6:
                break
            if self.parent_pid is not None and time.monotonic() - last_parent_check > 0.5:
                last_parent_check = time.monotonic()
                if os.getppid() != self.parent_pid:
                    self.exit_reason = "parent exited"
                    break
            if self.ls_sock is not None:
                r, _, _ = select.select(socks, [], [], 0.5)
                if self.mav_sock in r:
                    self._drain_mavlink()
                if self.ls_sock in r:
                    self._drain_lockstep()
                if time.monotonic() - self.last_grant_wall > self.idle_timeout_s:
                    self.exit_reason = "lockstep idle timeout"
                    break
            else:
                wait = min(0.5, self.clock.seconds_to_next_step())
                r, _, _ = select.select(socks, [], [], wait)
                if r:
                    self._drain_mavlink()
                n = self.clock.steps_due()
                if n:
                    self.run_steps(n)
                    self.clock.advance(n)
        return self.stats()

    def stats(self) -> dict:
        wall = time.monotonic() - self.wall_start
        sim_s = self.now_us / 1e6
        cpu = os.times()
        return {
            "sysid": self.surface.sysid,
            "steps": self.step_count,
            "sim_time_s": sim_s,
            "wall_s": wall,
            "physics_wall_s": self.physics_wall_s,
            "cpu_s": time.process_time(),    # this process's user + system CPU seconds, every thread
            # the split (issue 13: signed autopilots use 7-10 % more CPU than the signing calls explain)
            "cpu_user_s": cpu.user,
            "cpu_sys_s": cpu.system,
            "realtime_factor": sim_s / wall if wall > 0 else 0.0,
            "sent": self.sent,
            "send_errors": self.send_errors,
            "rx_dgrams": self.rx_dgrams,
            "rx_dgrams_no_msg": self.rx_dgrams_no_msg,
            "rx_oversize_dropped": self.rx_oversize_dropped,
            "realtime_lagged_steps": self.clock.lagged_steps if self.clock is not None else 0,
            "lockstep_grants": self.tracker.grants,
            "lockstep_duplicates": self.tracker.duplicates,
            "lockstep_auth": self.lockstep_key is not None,
            "lockstep_unauth": self.ls_unauth,
            "lockstep_replays": self.tracker.replays,
            "rcvbuf_bytes": self.rcvbuf_bytes,
            "rx_rate_dropped": self.rate_limiter.dropped,
            "drain_budget_hits": self.drain_budget_hits,
            "max_steps_at_once": self.max_steps_at_once,
            "max_decoded_per_drain": self.max_decoded_per_drain,
            "signing": self.surface.signing_gate is not None,
            "mode": self.surface.mode,
            "mode_changes": list(self.surface.mode_log),
            "mode_requests": list(self.surface.mode_requests),
            "routed": self.routed,
            "armed": self.surface.armed,
            "exit_reason": self.exit_reason,
            "counters": self.surface.stats(),
            "unhandled_types": dict(self.surface.unhandled_types),
            "unsupported_commands": {str(k): v for k, v in self.surface.unsupported_commands.items()},
        }


# ---------------------------------------------------------------------- CLI
def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    ap = UsageParser(prog="skyweave sitl", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instance", type=bounded_int(0, MAX_INSTANCE), default=0,
                    help=f"instance I in [0, {MAX_INSTANCE}]: sysid 1+I, ports base+10*I (+1)")
    ap.add_argument("--base-port", type=int, default=BASE_PORT, help="port of instance 0 (default %(default)s)")
    ap.add_argument("--port", type=int, default=None, help="MAVLink UDP port (default base+10*I)")
    ap.add_argument("--lockstep-port", type=int, default=None, help="lockstep UDP port (default MAVLink port+1)")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default %(default)s)")
    ap.add_argument("--out", type=_hostport, action="append", default=[],
                    help="also stream MAVLink to HOST:PORT (repeatable), e.g. 127.0.0.1:14550 for QGC")
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime")
    ap.add_argument("--speed", type=float, default=1.0, help="realtime speed factor (default 1)")
    ap.add_argument("--rate-hz", type=float, default=120.0, help="physics rate (default 120)")
    ap.add_argument("--model", choices=("jsbsim", "kinematic"), default="jsbsim",
                    help="flight model: JSBSim aircraft (default) or the kinematic test stand-in")
    ap.add_argument("--position", type=float, nargs=3, default=(0.0, 0.0, 100.0), metavar=("E", "N", "U"),
                    help="start position, ENU metres about the origin (default 0 0 100)")
    ap.add_argument("--heading-deg", type=float, default=0.0, help="start heading, deg from north, clockwise")
    ap.add_argument("--airspeed", type=float, default=None, help="start airspeed m/s (default AIRSPEED_CRUISE)")
    ap.add_argument("--origin", nargs="+", default=["47.397742,8.545594,0"], metavar="LAT,LON,ALT",
                    help="the mission's geodetic origin (deg, deg, m AMSL), where ENU (0,0,0) is = home; "
                         "'LAT,LON,ALT' or three numbers (default %(default)s)")
    ap.add_argument("--ekf-origin", nargs="+", default=None, metavar="LAT,LON,ALT",
                    help="this autopilot's EKF origin: LOCAL_POSITION_NED, HOME_POSITION x/y/z and "
                         "GPS_GLOBAL_ORIGIN refer to it (default: the mission origin)")
    ap.add_argument("--dialect", choices=("ardupilot", "px4"), default="ardupilot",
                    help="ardupilot: ArduPlane modes (default). px4: PX4's documented fixed-wing offboard "
                         "behaviour EMULATED, not PX4: PX4 custom_mode encoding, OFFBOARD only after a "
                         "setpoint stream > 2 Hz, COM_OF_LOSS_T / COM_OBL_RC_ACT fallback")
    ap.add_argument("--mode", default="FBWA", choices=sorted(n for n in MODE_BY_NAME if n != "AUTO"),
                    help="initial mode (default FBWA; AUTO needs an uploaded mission)")
    ap.add_argument("--armed", action="store_true", help="start armed (default: disarmed, throttle 0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the flight model's randomness")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="set a parameter at start (repeatable)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this much simulated time, s")
    ap.add_argument("--idle-timeout", type=float, default=600.0,
                    help="lockstep: exit after this many wall seconds without a grant (default 600)")
    ap.add_argument("--parent-pid", type=int, default=None,
                    help="exit when our parent is no longer this pid (harnesses pass their pid: no orphans)")
    ap.add_argument("--no-batch", action="store_true",
                    help="one MAVLink frame per UDP datagram (default: frames of one tick share datagrams)")
    ap.add_argument("--stats-file", type=Path, default=None, help="write the run's counters as JSON on exit")
    ap.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                    help="MAVLink 2 signing key file (64 hex digits, `skyweave keygen`): sign our stream and "
                         "accept setpoints/commands only if signed with it (docs/security.md)")
    ap.add_argument("--signing-state", type=Path, default=None, metavar="FILE",
                    help="signing timestamps persisted across restarts (default: <signing key>.state next to "
                         "the key; MAVLink signing spec)")
    ap.add_argument("--lockstep-key", type=Path, default=None, metavar="FILE",
                    help="authenticate the lockstep protocol with this 32-byte key (64 hex digits, 0600; "
                         "HMAC-SHA256/128 on GRANT/DONE, replays refused; sitl/clock.py)")
    ap.add_argument("--realtime-epoch", action="store_true",
                    help="SYSTEM_TIME from the wall clock (default: fixed epoch + sim time, deterministic)")
    add_environment_args(ap)
    ap.add_argument("--mission-seed", type=int, default=None, metavar="N",
                    help="the mission's seed (the launcher passes it): the formation's common GNSS error "
                         "(--gps-common-fraction > 0) is drawn from it, identical in every autopilot")
    add_log_level_arg(ap)
    return ap


def parse_geodetic(tokens, option: str) -> tuple[float, float, float]:
    """``['LAT,LON,ALT']`` or ``['LAT', 'LON', 'ALT']`` -> (lat deg, lon deg, alt m); ValueError
    with the option's name on anything else (not finite, latitude beyond 90, longitude beyond 180)."""
    parts = [p for t in tokens for p in str(t).split(",") if p.strip() != ""]
    if len(parts) != 3:
        raise ValueError(f"{option}: expected LAT,LON,ALT, got {' '.join(map(str, tokens))!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{option}: not numbers: {' '.join(map(str, tokens))!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
        raise ValueError(f"{option}: out of range: {lat}, {lon}, {alt}")
    return lat, lon, alt


def make_flight(model: str, position, heading_rad: float, airspeed_mps: float, dt_s: float,
                seed: int, params=None, origin: tuple[float, float, float] | None = None) -> FlightModel:
    if model == "kinematic":
        return KinematicFlight(position, heading_rad, airspeed_mps, dt_s, seed)
    return JsbsimFlight(position, heading_rad, airspeed_mps, dt_s, seed, params=params, origin=origin)


def main(argv: list[str] | None = None) -> int:
    """``skyweave sitl``: a usage error is one line ``error: <field>: <problem>``, exit 2."""
    return guarded(lambda: _main(argv))


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    try:
        args.origin = parse_geodetic(args.origin, "--origin")
        ekf_origin = parse_geodetic(args.ekf_origin, "--ekf-origin") if args.ekf_origin else None
    except ValueError as exc:
        raise UsageError(str(exc).split(":", 1)[0] if ":" in str(exc) else "--origin",
                         str(exc).split(":", 1)[1].strip() if ":" in str(exc) else str(exc)) from None
    mav_port, ls_port = instance_ports(args.instance, args.base_port)
    mav_port = args.port if args.port is not None else mav_port
    ls_port = args.lockstep_port if args.lockstep_port is not None else mav_port + 1
    for flag, v in (("--speed", args.speed), ("--rate-hz", args.rate_hz)):
        if not (math.isfinite(v) and v > 0):
            raise UsageError(flag, f"must be a finite number > 0, got {v}")
    if not 0 < mav_port <= 65535 or not 0 < ls_port <= 65535:
        raise UsageError("--port", f"MAVLink port {mav_port} / lockstep port {ls_port} outside [1, 65535]")
    unix = (lambda now_us: int(time.time() * 1e6)) if args.realtime_epoch else None
    signing_key, signing_ts, sig_state = None, 0, None
    if args.signing_key is not None:
        signing_key = load_key(args.signing_key)
        # signing time is wall time, even in lockstep; never below the persisted one (restart)
        sig_state = SigningStateFile(args.signing_state or state_path_for(args.signing_key))
        stored = sig_state.load()
        signing_ts = max(signing_timestamp(time.time()), stored.timestamp)
    lockstep_key = load_key(args.lockstep_key) if args.lockstep_key is not None else None
    cfg = SurfaceConfig(sysid=1 + args.instance, origin_lat_deg=args.origin[0], origin_lon_deg=args.origin[1],
                        origin_alt_m=args.origin[2], armed=args.armed, initial_mode=MODE_BY_NAME[args.mode],
                        unix_time_us=unix, signing_key=signing_key, signing_timestamp=signing_ts,
                        ekf_origin=ekf_origin, dialect=args.dialect)
    surface = AutopilotSurface(cfg)
    if sig_state is not None:
        sig_state.restore(surface.signing_gate, stored)
    surface.params.force("SIM_RATE_HZ", args.rate_hz)
    for item in args.param:
        name, _, value = item.partition("=")
        try:
            surface.params.set(name.strip(), float(value))
        except (ValueError, KeyError) as exc:
            raise UsageError("--param", f"{item!r}: {exc}") from None
    airspeed = args.airspeed if args.airspeed is not None else surface.params.get("AIRSPEED_CRUISE")
    try:
        env = environment_from_args(args)
    except ValueError as exc:
        raise UsageError(str(exc).split(":", 1)[0], str(exc).split(":", 1)[1].strip()) from None
    flight = make_flight(args.model, args.position, math.radians(args.heading_deg), airspeed,
                         1.0 / args.rate_hz, args.seed, params=surface.params, origin=tuple(args.origin))
    try:    # issue 15: weather in JSBSim, the reported state an estimate (the one hook; sitl.weather)
        flight = environment_flight(flight, env, args.seed, args.model, mission_seed=args.mission_seed)
    except ValueError as exc:
        raise UsageError("--model", str(exc)) from None
    surface.truth_source = getattr(flight, "true_state", None)     # SIM_STATE = truth (SITL only)
    proc = AutopilotProcess(flight, surface, mav_port=mav_port,
                            lockstep_port=ls_port if args.clock == "lockstep" else None,
                            speed=args.speed, host=args.host, outs=args.out,
                            idle_timeout_s=args.idle_timeout, duration_s=args.duration,
                            batch=not args.no_batch, lockstep_key=lockstep_key)
    proc.signing_state = sig_state

    if args.parent_pid is not None:
        proc.parent_pid = args.parent_pid
    # The loop allocates many short-lived objects and almost no reference cycles: freeze the
    # start-up heap and collect rarely (about 15 % faster steps, measured A/B in-process).
    gc.freeze()
    gc.set_threshold(GC_THRESHOLD_GEN0, 50, 50)

    def _stop(signum, frame):
        proc.stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    if args.parent_pid is not None and os.getppid() == args.parent_pid:
        set_pdeathsig(signal.SIGTERM)       # the launcher's death (even SIGKILL) stops us (issue 13.4)
    try:
        stats = proc.run()
    finally:
        proc.close()
        if sig_state is not None:
            sig_state.save(surface.signing_gate)
    stats["exit_reason"] = proc.exit_reason
    if args.stats_file is not None:
        args.stats_file.write_text(json.dumps(stats, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
