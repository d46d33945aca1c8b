"""Scripted clients of the SITL autopilot: start a process, talk MAVLink, drive lockstep.

Used by the integration tests and the benchmarks. :class:`SitlProcess` starts
``python -m sitl.autopilot`` as a real OS process on free 127.0.0.1 ports and
always kills it on exit; :class:`SitlClient` is a pymavlink GCS (``udpout`` to
the autopilot's port) plus, in lockstep, the :class:`~sitl.clock.LockstepCoordinator`.
Every wait has a wall-clock timeout.
"""

from __future__ import annotations

import json
import math
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from sitl.clock import LockstepCoordinator  # noqa: E402
from sitl.mavlink_surface import MODE_BY_NAME, SUPPORTED_MODES, mavlink, roll_pitch_yaw_to_quaternion  # noqa: E402
from companion.signing import signing_timestamp
from companion.setpoint import AccelSetpointTracker

REPO_ROOT = Path(__file__).resolve().parents[1]
GCS_SYSID: int = 255
GCS_COMPID: int = mavlink.MAV_COMP_ID_MISSIONPLANNER


def ephemeral_port_range() -> tuple[int, int]:
    """The kernel's ephemeral (auto-assigned) port range (Linux; the IANA range elsewhere)."""
    try:
        lo, hi = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return lo, hi
    except (OSError, ValueError):
        return 49152, 65535


def free_udp_pairs(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct ports p such that UDP p and p+1 are free now (MAVLink + lockstep), chosen
    OUTSIDE the kernel's ephemeral range: the autopilot binds them only later, and in between every
    ``udpout`` client socket (a companion's, a test's) gets an ephemeral port that could otherwise
    be one chosen here (seen in CI: a SITL exiting with "address already in use"). The search
    starts at a random even offset so that repeated and concurrent callers rarely probe the same
    ports (ports are not part of any result: the run's seed is not used)."""
    lo, hi = ephemeral_port_range()
    base, top = (10000, lo - 2) if lo - 10000 >= 4 * n + 100 else (hi + 1, 65533)
    span = (top - base) // 2
    if span < n:
        raise RuntimeError(f"no room for {n} UDP port pairs outside the ephemeral range {lo}-{hi}")
    first = random.Random(os.getpid() ^ time.monotonic_ns()).randrange(span)
    out: list[int] = []
    for k in range(span):
        p = base + 2 * ((first + k) % span)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                a.bind((host, p))
                b.bind((host, p + 1))
        except OSError:
            continue
        out.append(p)
        if len(out) == n:
            return out
    raise RuntimeError(f"no {n} free UDP port pairs in {base}-{top}")


def free_port_pair(host: str = "127.0.0.1") -> int:
    """A port p such that UDP p and p+1 are free now (see :func:`free_udp_pairs`)."""
    return free_udp_pairs(1, host)[0]


def _reject_unsigned(mav, msg_id: int) -> bool:
    """pymavlink allow_unsigned_callback: no unsigned telemetry (counted in signing.reject_count)."""
    return False


class SitlProcess:
    """One ``sitl.autopilot`` OS process; a context manager that always kills it.

    ``extra_args`` go to the autopilot CLI. ``stats()`` reads the JSON the
    process writes on exit (after :meth:`stop`).
    """

    def __init__(self, *, clock: str = "lockstep", model: str = "jsbsim", instance: int = 0,
                 port: int | None = None, extra_args: list[str] | None = None, speed: float = 1.0,
                 idle_timeout_s: float = 120.0) -> None:
        self.port = free_port_pair() if port is None else port
        self.lockstep_port = self.port + 1
        self.clock = clock
        self.sysid = 1 + instance
        self._tmp = tempfile.TemporaryDirectory(prefix="skyweave_sitl_")
        self.stats_path = Path(self._tmp.name) / "stats.json"
        self.log_path = Path(self._tmp.name) / "autopilot.log"
        self.cmd = [sys.executable, "-m", "sitl.autopilot", "--instance", str(instance), "--port", str(self.port),
                    "--lockstep-port", str(self.lockstep_port), "--clock", clock, "--model", model,
                    "--speed", str(speed), "--idle-timeout", str(idle_timeout_s),
                    "--stats-file", str(self.stats_path), "--parent-pid", str(os.getpid())] + list(extra_args or [])
        self.proc: subprocess.Popen | None = None

    def start(self) -> "SitlProcess":
        env = dict(os.environ, MAVLINK20="1", JSBSIM_DEBUG="0")
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(self.cmd, cwd=str(REPO_ROOT), env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, wait, then SIGKILL; returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        self._log.close()
        return self.proc.returncode

    def stats(self) -> dict:
        return json.loads(self.stats_path.read_text())

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> "SitlProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def cleanup(self) -> None:
        self._tmp.cleanup()


@dataclass
class Telemetry:
    """Time series a client collected (simulated time from the messages' time_boot_ms)."""

    attitude: list[tuple[float, float, float, float]] = field(default_factory=list)  # t_s, roll, pitch, yaw
    position: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    # t_s, x, y, z (NED m), vx, vy, vz (NED m/s)
    statustext: list[tuple[float, str]] = field(default_factory=list)  # client sim time at receipt, text
    heartbeat: list[tuple[float, int, int]] = field(default_factory=list)  # client time, custom_mode, base_mode


class SitlClient:
    """pymavlink GCS for one autopilot, plus the lockstep coordinator when given a lockstep port."""

    def __init__(self, port: int, lockstep_port: int | None = None, *, sysid: int = 1,
                 host: str = "127.0.0.1", timeout_s: float = 10.0, wanted: set[str] | None = None,
                 signing_key: bytes | None = None, signing_link_id: int = 1,
                 lockstep_key: bytes | None = None) -> None:
        self.sysid = sysid
        #: message names :meth:`drain` decodes (None: all); others are skipped undecoded
        self.wanted_ids = None if wanted is None else {getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in wanted}
        self.skipped = 0
        self.timeout_s = timeout_s
        self.conn = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=GCS_SYSID,
                                               source_component=GCS_COMPID, dialect="ardupilotmega")
        self.mav = self.conn.mav
        if signing_key is not None:  # sign everything we send; accept only signed telemetry

            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True, allow_unsigned_callback=_reject_unsigned,
                                    initial_timestamp=signing_timestamp(time.time()), link_id=signing_link_id)
        self.coord = LockstepCoordinator([(host, lockstep_port)], timeout_s=timeout_s, key=lockstep_key) \
            if lockstep_port is not None else None
        self.tel = Telemetry()
        self.last: dict[str, object] = {}
        self.sim_time_s = 0.0
        self.wall_in_step_s = 0.0

    def close(self) -> None:
        self.conn.close()
        if self.coord is not None:
            self.coord.close()

    def __enter__(self) -> "SitlClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ receive
    def _record(self, m) -> None:
        t = m.get_type()
        self.last[t] = m
        if t == "ATTITUDE":
            self.tel.attitude.append((m.time_boot_ms / 1000.0, m.roll, m.pitch, m.yaw))
        elif t == "LOCAL_POSITION_NED":
            self.tel.position.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z, m.vx, m.vy, m.vz))
        elif t == "STATUSTEXT":
            self.tel.statustext.append((self.sim_time_s, m.text))
        elif t == "HEARTBEAT" and m.get_srcSystem() == self.sysid:
            self.tel.heartbeat.append((self.sim_time_s, m.custom_mode, m.base_mode))

    def drain(self) -> list:
        """Read everything already received (no waiting).

        Reads the UDP socket directly and parses each datagram (mavutil's
        recv_match per message costs more than the autopilot's physics step).
        """
        out = []
        sock = self.conn.port
        while True:
            try:
                data = sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                continue
            if self.wanted_ids is not None:
                data = self._keep_wanted(data)
                if not data:
                    continue
            try:
                msgs = self.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    continue
                self._record(m)
                out.append(m)

    def _keep_wanted(self, data: bytes) -> bytes:
        """The MAVLink 2 frames of a datagram whose id is wanted (header peek, no decode)."""
        out, i, n = [], 0, len(data)
        while i + 10 <= n and data[i] == mavlink.PROTOCOL_MARKER_V2:
            length = data[i + 1] + mavlink.HEADER_LEN_V2 + 2
            if data[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED:
                length += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
            if (data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) in self.wanted_ids:
                out.append(data[i:i + length])
            else:
                self.skipped += 1
            i += length
        if i < n:  # not MAVLink 2 framing: leave it to the parser
            out.append(data[i:])
        return b"".join(out)

    def wait(self, mtype: str | list[str], timeout_s: float | None = None, cond=None):
        """Wait (bounded) for a message of ``mtype`` satisfying ``cond``; None on timeout.

        In lockstep mode nothing streams between grants, so use this only for
        direct answers (COMMAND_ACK, PARAM_VALUE, ...).
        """
        types = [mtype] if isinstance(mtype, str) else list(mtype)
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self._record(m)
            if m.get_type() in types and (cond is None or cond(m)):
                return m

    # ------------------------------------------------------------ send
    def hello(self) -> None:
        """A GCS heartbeat: the autopilot streams to senders it has heard from."""
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def _retry(self, send, mtype: str, cond, timeout_s: float | None, retry_s: float):
        """Send, wait up to ``retry_s`` for the answer, re-send (UDP may drop); bounded by ``timeout_s``."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        attempt = 0
        while True:
            send(attempt)
            attempt += 1
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.wait(mtype, min(retry_s, left), cond=cond)
            if m is not None or time.monotonic() >= deadline:
                return m

    def command(self, cmd: int, *params: float, timeout_s: float | None = None, retry_s: float = 1.0):
        """COMMAND_LONG, re-sent (``confirmation`` counting up) until its COMMAND_ACK; None on timeout."""
        p = (list(params) + [0.0] * 7)[:7]
        return self._retry(lambda k: self.mav.command_long_send(self.sysid, 1, cmd, min(k, 255), *p),
                           "COMMAND_ACK", lambda m: m.command == cmd, timeout_s, retry_s)

    def arm(self, on: bool = True):
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0)

    def set_mode(self, name: str):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            MODE_BY_NAME[name])

    def set_param(self, name: str, value: float, timeout_s: float | None = None, retry_s: float = 1.0):
        """PARAM_SET, re-sent until the PARAM_VALUE of ``name`` comes back; None on timeout."""
        return self._retry(lambda k: self.mav.param_set_send(self.sysid, 1, name.encode(), float(value),
                                                             mavlink.MAV_PARAM_TYPE_REAL32),
                           "PARAM_VALUE", lambda m: m.param_id == name, timeout_s, retry_s)

    def attitude_target(self, roll_rad: float, pitch_rad: float, thrust: float, yaw_rad: float = 0.0,
                        type_mask: int = 0b0000_0111) -> None:
        """SET_ATTITUDE_TARGET as ArduPlane GUIDED takes it (body rates ignored, mask 7)."""
        q = roll_pitch_yaw_to_quaternion(roll_rad, pitch_rad, yaw_rad)
        self.mav.set_attitude_target_send(int(self.sim_time_s * 1000) % 2**32, self.sysid, 1, type_mask,
                                          q, 0.0, 0.0, 0.0, float(thrust))

    def send_setpoint(self, sp) -> None:
        """Send a :class:`companion.setpoint.AttitudeSetpoint` (quaternion, thrust, type_mask)."""
        self.mav.set_attitude_target_send(int(self.sim_time_s * 1000) % 2**32, self.sysid, 1, int(sp.type_mask),
                                          [float(v) for v in sp.quaternion_wxyz], 0.0, 0.0, 0.0, float(sp.thrust))

    def velocity_enu(self):
        """Latest LOCAL_POSITION_NED velocity as ENU m/s (None before the first one)."""
        m = self.last.get("LOCAL_POSITION_NED")
        return None if m is None else (m.vy, m.vx, -m.vz)

    def position_enu(self):
        m = self.last.get("LOCAL_POSITION_NED")
        return None if m is None else (m.y, m.x, -m.z)

    def yaw(self) -> float:
        m = self.last.get("ATTITUDE")
        return 0.0 if m is None else m.yaw

    # ------------------------------------------------------------ lockstep
    def step(self, n: int = 1) -> list:
        """Grant ``n`` physics steps, wait for DONE, return the telemetry they produced."""
        if self.coord is None:
            raise ValueError("step() needs a lockstep port")
        t0 = time.perf_counter()
        done = self.coord.step(n)
        self.wall_in_step_s += time.perf_counter() - t0
        d = next(iter(done.values()))
        self.sim_time_s = d.sim_time_us / 1e6
        return self.drain()

    def run_for(self, seconds: float, chunk_steps: int = 12, rate_hz: float = 120.0, each=None) -> None:
        """Lockstep-run ``seconds`` of sim time in grants of ``chunk_steps``; ``each(self)`` before each grant."""
        n_chunks = int(round(seconds * rate_hz / chunk_steps))
        for _ in range(n_chunks):
            if each is not None:
                each(self)
            self.step(chunk_steps)

    def mode_name(self) -> str | None:
        hb = self.last.get("HEARTBEAT")
        return SUPPORTED_MODES.get(hb.custom_mode) if hb is not None else None


def connect_lockstep(proc: SitlProcess, timeout_s: float = 30.0, wanted: set[str] | None = None,
                     signing_key: bytes | None = None, lockstep_key: bytes | None = None) -> SitlClient:
    """Client for a lockstep process: waits (bounded) until it answers, grants one step."""
    c = SitlClient(proc.port, proc.lockstep_port, sysid=proc.sysid, timeout_s=timeout_s, wanted=wanted,
                   signing_key=signing_key, lockstep_key=lockstep_key)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not proc.alive():
            raise RuntimeError(f"SITL process exited early:\n{proc.log()}")
        c.hello()
        m = c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout_s=0.5)
        if m is not None:
            c.step(1)
            return c
    c.close()
    raise TimeoutError(f"SITL on port {proc.port} did not answer within {timeout_s} s:\n{proc.log()}")


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def accel_controller(a_fn, tracker=None):
    """A scripted companion step for ``SitlClient.run_for(each=...)``: ENU acceleration
    ``a_fn(client, v_enu)`` -> ``companion.setpoint.AccelSetpointTracker`` (one per UAV, timed
    by the autopilot's LOCAL_POSITION_NED clock) -> SET_ATTITUDE_TARGET."""

    tracker = tracker if tracker is not None else AccelSetpointTracker()

    def each(c: "SitlClient") -> None:
        v = np.array(c.velocity_enu())
        t_s = c.last["LOCAL_POSITION_NED"].time_boot_ms / 1000.0
        c.send_setpoint(tracker.update(t_s, a_fn(c, v), v, c.yaw()))
    return each


def horizontal_axes(v_enu) -> tuple[np.ndarray, np.ndarray]:
    """(left, along) horizontal unit vectors of an ENU velocity ``[3]`` (left = z x along)."""
    vh = np.array([v_enu[0], v_enu[1], 0.0])
    vh /= np.linalg.norm(vh)
    return np.cross([0.0, 0.0, 1.0], vh), vh
