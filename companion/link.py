"""MAVLink link of a companion computer to its autopilot (pymavlink; no zenoh, no math).

``AutopilotLink(connection)`` takes a pymavlink connection string, as on hardware:
``udpout:127.0.0.1:5760`` (SITL), ``udpin:0.0.0.0:14550``, ``/dev/ttyAMA0,921600``
(serial: a flight controller's TELEM port). For the Skyweave SITL in lockstep, the simulation
passes a :class:`StepClock` (``lockstep=``; ``sitl.lockstep_companion`` makes it from the SITL's
lockstep port) that makes the companion the owner of its autopilot's time: :meth:`grant` runs
``n`` physics steps, and the telemetry they produced is read right after.

Every received message and every sent setpoint goes to the optional telemetry log
(``.tlog``: 8-byte big-endian microsecond timestamp + raw MAVLink frame, what
``mavlogdump.py`` and MAVExplorer read). Timestamps are ``TLOG_EPOCH_US`` + the
autopilot's ``time_boot_ms`` (deterministic in lockstep), or the wall clock when
``wall_clock_log`` is set.

``signing_key`` (32 bytes, :func:`companion.signing.load_key`) turns on MAVLink 2 signing:
every message we send is signed, and incoming messages are accepted only if signed with
the same key (unsigned or wrongly signed telemetry is dropped and counted in
``self.mav.signing``: ``goodsig_count``, ``badsig_count``, ``reject_count``). Incoming
signatures are checked by :class:`companion.signing.SignatureGate` (signature before
timestamp), not by pymavlink's ``check_signature``.

Identity and hygiene (issue 12 item 2): the link speaks as system ``target_system`` (the
aircraft's), component MAV_COMP_ID_ONBOARD_COMPUTER (191), and sends its own HEARTBEAT
(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz from :meth:`drain`. The autopilot's
mode and armed flag (:attr:`autopilot_mode`, :attr:`autopilot_mode_name`, :attr:`armed`) are read
ONLY from the HEARTBEAT of the autopilot component (component 1, a vehicle type, not
MAV_AUTOPILOT_INVALID), or (ArduPilot) its ACCEPTED answer to our own DO_SET_MODE
(``companion.link_hygiene``); other heartbeats of the aircraft (gimbal 154, camera, another onboard
computer) are counted in :attr:`hb_ignored`. :meth:`request_streams` asks for each message's rate
with MAV_CMD_SET_MESSAGE_INTERVAL (511), falling back to REQUEST_DATA_STREAM, and
:meth:`verify_streams` warns (``logging``) about streams below 80 % of the rate asked.
GPS_GLOBAL_ORIGIN / HOME_POSITION are kept as :attr:`gps_origin` / :attr:`home`
(:class:`companion.geodetic.GeodeticOrigin`). Engage / disengage requests addressed to the
companion (COMMAND_LONG MAV_CMD_USER_1 param1 1 / 0, or PARAM_SET ``SKW_ENGAGE`` 1 / 0, from any
system: a GCS routed through the autopilot) are acknowledged and queued for
:meth:`pop_companion_requests`.
"""

from __future__ import annotations

import collections
import math
import select
import struct
import time
from pathlib import Path
from typing import Protocol

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.constants import MAVLINK_MAX_DECODE_BYTES
from companion.recorder import FrameLog
from companion.signing import SignatureGate, signing_timestamp
from companion.dialect import AutopilotDialect
from companion.link_hygiene import (AUTOPILOT_COMPID, COMPANION_COMPID, ENGAGE_PARAM,  # noqa: F401 (re-exported)
                                    HEARTBEAT_PERIOD_S, NOT_AUTOPILOT_TYPES, CompanionRequest, LinkHygiene)

#: tlog timestamps = this epoch + simulated time (2026-01-01T00:00:00Z).
TLOG_EPOCH_US: int = 1_767_225_600_000_000
#: ArduPlane custom mode numbers used here.
MODE_GUIDED: int = 15
MODE_LOITER: int = 12
WANTED = ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "HEARTBEAT", "COMMAND_ACK",
          "STATUSTEXT", "SIM_STATE")
#: Input validation of the telemetry the companion flies on: these fields must be finite and within
#: TELEMETRY_ABS_MAX, or the message is dropped and counted (``AutopilotLink.rx_rejected``).
TELEMETRY_FINITE_FIELDS: dict[str, tuple[str, ...]] = {
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "VFR_HUD": ("airspeed", "groundspeed", "alt", "climb"),
}
TELEMETRY_ABS_MAX: float = 1e7


def _reject_unsigned(mav, msg_id: int) -> bool:
    """pymavlink allow_unsigned_callback: accept no unsigned message (and count it in reject_count,
    which pymavlink only does when a callback is set)."""
    return False


class StepClock(Protocol):
    """A simulated autopilot's physics clock (lockstep SITL only; a real autopilot has none).
    ``step(n)`` lets the autopilot run ``n`` physics steps and returns when it has; the simulation
    supplies the implementation (``sitl.clock.LockstepCoordinator``), the companion never imports it."""

    def step(self, n_steps: int) -> object: ...

    def close(self) -> None: ...


def _starts_signed_v2(data: bytes) -> bool:
    """The datagram starts with a MAVLink 2 frame header whose incompat flags say signed
    (``0xFD``, ``len``, ``incompat_flags & MAVLINK_IFLAG_SIGNED``) and is long enough for one
    signed frame (10-byte header, 2-byte CRC, 13-byte signature)."""
    return (len(data) >= 25 and data[0] == mavlink.PROTOCOL_MARKER_V2
            and (data[2] & mavlink.MAVLINK_IFLAG_SIGNED) != 0)


class AutopilotLink(LinkHygiene):
    def __init__(self, connection: str, *, target_system: int = 1, lockstep: StepClock | None = None,
                 tlog: Path | None = None, wall_clock_log: bool = False, timeout_s: float = 20.0,
                 signing_key: bytes | None = None, signing_link_id: int = 1,
                 dialect: AutopilotDialect | None = None, auto_heartbeat: bool = True,
                 rate_window_s: float = 5.0) -> None:
        self.conn = mavutil.mavlink_connection(connection, source_system=int(target_system),
                                               source_component=COMPANION_COMPID, dialect="ardupilotmega",
                                               autoreconnect=True)
        self.mav = self.conn.mav
        if isinstance(self.conn, mavutil.mavudp):   # room for bursts between two reads (one per cycle)
            import socket

            try:
                self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            except OSError:
                pass
        self.signing_gate = None
        if signing_key is not None:

            ts = signing_timestamp(time.time())
            self.signing_gate = gate = SignatureGate(signing_key, ts)
            self.conn.setup_signing(gate.key, sign_outgoing=True, allow_unsigned_callback=_reject_unsigned,
                                    initial_timestamp=ts, link_id=int(signing_link_id))

            sg = self.mav.signing
            check = gate.check

            def _check(msgbuf, src_system, src_component):
                # per received frame: the gate reads the bytearray pymavlink hands us (no copy)
                if check(msgbuf, src_system, src_component) != "ok":
                    return False
                if gate.timestamp > sg.timestamp:   # sign next with the newest time seen (spec)
                    sg.timestamp = gate.timestamp
                return True

            self.mav.check_signature = _check  # decode() calls self.check_signature(...)
        self.target_system = int(target_system)
        self.timeout_s = timeout_s
        self.last: dict[str, object] = {}
        self.received = 0
        #: dropped input (issue 8 item 5): undecodable frames, messages not from the autopilot
        #: (``target_system``), telemetry with non-finite / absurd fields
        self.rx_rejected: dict[str, int] = {"bad_data": 0, "partial": 0, "other_sender": 0, "bad_fields": 0,
                                             "other_component": 0, "oversize": 0, "not_signed": 0}
        #: UDP: datagrams read / of those, the ones from which no message was admitted
        self.rx_dgrams = 0
        self.rx_dgrams_rejected = 0
        #: whole frames only, even on a full disk (companion.recorder.FrameLog)
        self._tlog = FrameLog(tlog) if tlog is not None else None
        self._wall = wall_clock_log
        #: SITL only: the simulator's step clock, supplied by the simulation (``sitl.lockstep_companion``)
        self.coord = lockstep
        self.sim_time_s = 0.0
        # issue 8: link impairments (impair()) and the failsafes' view of the autopilot
        self.up = self.down = None          #: companion.linkfaults.ChainChannel or None
        self.step_s: float | None = None
        self._rt_now_s = 0.0
        self._rxq: collections.deque = collections.deque()
        self._down_t = -math.inf
        self.truth_last: dict[str, object] = self.last   #: unimpaired telemetry (the same dict without faults)
        self._truth_mav = None
        self.last_rx_s = 0.0                #: link time of the last message from the autopilot
        self.autopilot_mode: int | None = None   #: custom_mode of the autopilot component's last HEARTBEAT
        self._mode_asked: int | None = None
        self._init_hygiene(dialect, auto_heartbeat, rate_window_s)
        self.events: list = []              #: FaultEvent of this link (both directions)
        #: lockstep: re-send the cycle's setpoint every this many s of simulated time (None: once)
        self.repeat_s: float | None = None
        self._last_setpoint = None

    # ------------------------------------------------------------ impairments (issue 8)
    @property
    def clock_s(self) -> float:
        """Link time (s): the autopilot's simulated time in lockstep, else the time set by :meth:`set_time`."""
        return self.sim_time_s if self.coord is not None else self._rt_now_s

    def set_time(self, time_s: float) -> None:
        """Real time: the mission time the impairments run on (lockstep: the grants set it)."""
        self._rt_now_s = max(self._rt_now_s, float(time_s))

    def impair(self, to_autopilot=None, to_companion=None, *, step_s: float | None = None) -> None:
        """Run what we send through ``to_autopilot`` and what we receive through ``to_companion``
        (:class:`companion.linkfaults.ChainChannel`, None: perfect), on :attr:`clock_s`.

        Sent frames are submitted at the link time; in lockstep :meth:`grant` splits the cycle's
        physics steps where a delayed frame is due (``step_s``: one physics step, s) and writes it
        there. Received datagrams are submitted at the ``time_boot_ms`` of their first timed frame
        (clamped to [previous, now]; untimed ones: the previous time) and released when due; :attr:`truth_last` keeps the
        telemetry before impairment (SITL truth for the referee)."""
        self.up, self.down, self.step_s = to_autopilot, to_companion, step_s
        self._down_t = self.clock_s
        if to_companion is not None:
            self.truth_last = dict(self.last)
            self._truth_mav = mavlink.MAVLink(None)
            self._raw_recv = self.conn.recv
            self.conn.recv = self._recv_impaired

    def _recv_impaired(self, n=None):
        now = self.clock_s
        while True:
            data = self._raw_recv()
            if not data:
                break
            data = bytes(data)
            t = None
            try:
                for m in self._truth_mav.parse_buffer(data) or ():
                    if m.get_type() in WANTED:
                        self.truth_last[m.get_type()] = m
                    if t is None and hasattr(m, "time_boot_ms"):
                        t = m.time_boot_ms / 1000.0
            except Exception:       # the truth tap never breaks the link
                pass
            # untimed datagrams (HEARTBEAT, STATUSTEXT only) take the time of the last timed one
            t = min(max(self._down_t, self._down_t if t is None else t), now)
            self._down_t = t
            self.down.submit(t, data)
        if not self._rxq:
            self._down_t = max(self._down_t, now)
            self._rxq.extend(d.payload for d in self.down.poll(now))
        return self._rxq.popleft() if self._rxq else b""

    def _flush_up(self, now_s: float) -> None:
        for d in self.up.poll(now_s):
            self.conn.write(d.payload)

    def fault_events(self) -> list:
        """New :class:`companion.faults.FaultEvent` s of both directions (also kept in :attr:`events`)."""
        new = []
        for ch in (self.up, self.down):
            if ch is not None:
                new.extend(ch.drain_events())
        self.events.extend(new)
        return new

    def request_mode(self, custom_mode: int) -> None:
        """DO_SET_MODE without waiting (the failsafes; the answer arrives with the telemetry)."""
        self._mode_asked = int(custom_mode)
        self._send(self.mav.command_long_encode(self.target_system, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(custom_mode),
                                                0, 0, 0, 0, 0))

    def _admit(self, m) -> bool:
        """Input validation of one received message: only decodable messages from the autopilot
        (system ``target_system``, component 1) with finite, bounded telemetry fields are taken, and
        commands addressed to the companion from any system; the rest are dropped and counted in
        :attr:`rx_rejected` (never raised)."""
        if m.get_type() == "BAD_DATA":
            self.rx_rejected["bad_data"] += 1
            return False
        if self._to_companion(m):
            return True
        if m.get_srcSystem() != self.target_system:
            self.rx_rejected["other_sender"] += 1
            return False
        if m.get_srcComponent() != AUTOPILOT_COMPID:    # gimbal, camera, ...: not the autopilot's telemetry
            self.rx_rejected["other_component"] += 1
            self.hb_ignored += m.get_type() == "HEARTBEAT"
            return False
        for f in TELEMETRY_FINITE_FIELDS.get(m.get_type(), ()):
            v = getattr(m, f, None)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > TELEMETRY_ABS_MAX:
                self.rx_rejected["bad_fields"] += 1
                return False
        return True

    def _observe(self, m) -> None:
        """Link health, the autopilot's mode / armed flag (its own HEARTBEAT only), origins, rates
        and requests to the companion from one received message."""
        if self._to_companion(m):
            self._companion_request(m)
            return
        if m.get_srcSystem() != self.target_system:
            return
        self.last_rx_s = self.clock_s
        self._observe_hygiene(m)

    def signing_stats(self) -> dict[str, int]:
        """pymavlink's signing counters of this link (all 0 without a key)."""
        s = self.mav.signing
        return {"goodsig": s.goodsig_count, "badsig": s.badsig_count, "unsigned": s.unsigned_count,
                "rejected": s.reject_count}

    # ------------------------------------------------------------ log
    def _stamp_us(self) -> int:
        if self._wall:
            return int(time.time() * 1e6)
        m = self.last.get("ATTITUDE") or self.last.get("LOCAL_POSITION_NED")
        return TLOG_EPOCH_US + (int(m.time_boot_ms) * 1000 if m is not None else 0)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", self._stamp_us()) + bytes(buf))

    # ------------------------------------------------------------ receive
    def drain(self) -> int:
        """Read every message already received (no waiting); returns how many. Sends our 1 Hz
        HEARTBEAT first when due (``auto_heartbeat``)."""
        if self.up is not None:     # real time: delayed frames to the autopilot that are due now
            self._flush_up(self.clock_s)
        if self.auto_heartbeat:
            self.keepalive()
        n = 0
        while True:
            msgs = self._recv_msgs()
            if msgs is None:
                return n
            admitted = 0
            for m in msgs:
                if not self._admit(m):
                    continue
                admitted += 1
                n += 1
                self.received += 1
                self.last[m.get_type()] = m
                self._observe(m)
                self._log(m.get_msgbuf())
            if self._per_datagram and not admitted:
                self.rx_dgrams_rejected += 1

    def wait(self, mtype: str, timeout_s: float, cond=None):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self._per_datagram:
                msgs = self._recv_msgs()
                if msgs is None:
                    select.select([self.conn.port], [], [], 0.1)
                    continue
            else:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
                msgs = [] if m is None else [m]
            found, admitted = None, 0
            for m in msgs:          # every message of the datagram is taken, the first match returned
                if not self._admit(m):
                    continue
                admitted += 1
                self.last[m.get_type()] = m
                self._observe(m)
                self._log(m.get_msgbuf())
                if found is None and m.get_type() == mtype and (cond is None or cond(m)):
                    found = m
            if self._per_datagram and not admitted:
                self.rx_dgrams_rejected += 1
            if found is not None:
                return found
        return None

    @property
    def _per_datagram(self) -> bool:
        return isinstance(self.conn, mavutil.mavudp)

    def _recv_msgs(self) -> list | None:
        """Messages of the next waiting input (None: nothing waiting). UDP: one datagram decoded ON
        ITS OWN (:meth:`_datagram_msgs`); serial / TCP: pymavlink's stream parser, one message."""
        if not self._per_datagram:
            m = self.conn.recv_msg()
            return None if m is None else [m]
        data = self.conn.recv()
        if not data:
            return None
        return self._datagram_msgs(bytes(data))

    def _datagram_msgs(self, data: bytes) -> list:
        """Decode one UDP datagram by itself: a truncated or length-corrupted frame at its end is
        discarded (counted ``partial``) instead of swallowing the start of the next datagram, which
        pymavlink's stream parser does (measured: fuzzing a companion's link that way lost 30 % of
        the autopilot's real telemetry)."""
        mav = self.mav
        self.rx_dgrams += 1
        if len(data) > MAVLINK_MAX_DECODE_BYTES:    # no autopilot sends that: dropped undecoded (issue 13)
            self.rx_rejected["oversize"] += 1
            return []
        if self.signing_gate is not None and not _starts_signed_v2(data):
            # a signed link admits signed MAVLink 2 frames only, and an autopilot frame-aligns its
            # datagrams: anything else is dropped before pymavlink scans it byte by byte for a start
            # marker (the realtime fuzz: ~58 us of the companion's loop per garbage datagram)
            self.rx_rejected["not_signed"] += 1
            return []
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:           # a malformed frame pymavlink raises on: dropped, counted
            msgs = []
            self.rx_rejected["bad_data"] += 1
        if mav.buf_len() > 0:
            self.rx_rejected["partial"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
        return msgs

    # ------------------------------------------------------------ send
    def _send(self, msg) -> None:
        buf = msg.pack(self.mav)
        if self.up is not None:     # issue 8: through the impaired uplink
            self.up.submit(self.clock_s, buf)
            self._flush_up(self.clock_s)
        else:
            self.conn.write(buf)
        self._log(buf)

    def heartbeat(self) -> None:
        """Our HEARTBEAT: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, system_status
        :attr:`hb_system_status` (the companion sets it from its authority: ACTIVE while engaged)."""
        self._hb_next_s = self._rate_clock() + HEARTBEAT_PERIOD_S
        self._send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, int(getattr(self, "hb_system_status", mavlink.MAV_STATE_ACTIVE))))

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT from the companion (<= 50 characters kept): what a pilot's GCS shows (refusals, releases)."""
        self._send(self.mav.statustext_encode(int(severity), text[:50].encode()))

    def command(self, cmd: int, *params: float, timeout_s: float = 1.0, retries: int = 10):
        p = (list(params) + [0.0] * 7)[:7]
        for k in range(retries):
            self._send(self.mav.command_long_encode(self.target_system, 1, cmd, min(k, 255), *p))
            ack = self.wait("COMMAND_ACK", timeout_s, cond=lambda m: m.command == cmd)
            if ack is not None:
                return ack
        return None

    def handshake(self, set_mode: bool = True) -> None:
        """Heartbeat until the autopilot answers (it streams to the peers it has heard from),
        then GUIDED (the mode that takes SET_ATTITUDE_TARGET) if ``set_mode`` (legacy; with
        :mod:`companion.authority` pass False: the mode is requested only once engaged)."""
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            self.heartbeat()
            ack = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                               timeout_s=0.5, retries=1)
            if ack is not None:
                break
        else:
            hint = ""
            sg = self.mav.signing
            unsigned = sg.reject_count + self.rx_rejected["not_signed"]   # the pre-filter's drops count too
            if self.signing_gate is not None and (sg.badsig_count or unsigned):
                hint = (f" ({sg.badsig_count} wrongly signed / {unsigned} unsigned or rejected messages received: "
                        f"does the autopilot have the same signing key?)")
            raise TimeoutError(f"autopilot {self.target_system} did not answer within {self.timeout_s} s{hint}")
        if not set_mode:
            return
        ack = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED)
        if ack is None or ack.result != 0:
            raise RuntimeError(f"autopilot {self.target_system} refused GUIDED: {ack}")

    def send_setpoint(self, sp, time_s: float) -> None:
        """SET_ATTITUDE_TARGET from a :class:`companion.setpoint.AttitudeSetpoint` (ArduPlane GUIDED)."""
        msg = self.mav.set_attitude_target_encode(int(time_s * 1000) % 2**32, self.target_system, 1,
                                                  int(sp.type_mask), [float(v) for v in sp.quaternion_wxyz],
                                                  0.0, 0.0, 0.0, float(sp.thrust))
        self._last_setpoint = msg
        self._send(msg)

    def stop_setpoints(self) -> None:
        """Forget the last setpoint, so :meth:`grant` no longer repeats it (``repeat_s``): call it the
        cycle authority is lost (``companion.authority``: ``may_command`` and ``prestream`` false)."""
        self._last_setpoint = None

    # ------------------------------------------------------------ lockstep
    def grant(self, n_steps: int) -> None:
        if self.coord is None:
            raise ValueError("grant() needs a lockstep endpoint")
        if (self.up is None and not self.repeat_s) or not self.step_s:
            done = self.coord.step(n_steps)
            self.sim_time_s = next(iter(done.values())).sim_time_us / 1e6
        else:   # split the steps where a delayed frame is due or the setpoint is repeated
            left = int(n_steps)
            t0 = self.sim_time_s
            reps = []
            if self.repeat_s and self._last_setpoint is not None:
                j = 1
                while t0 + j * self.repeat_s < t0 + left * self.step_s - 1e-9:
                    reps.append(t0 + j * self.repeat_s)
                    j += 1
            while left > 0:
                now = self.sim_time_s
                if self.up is not None:
                    self._flush_up(now)
                if reps and reps[0] <= now + 1e-9:
                    reps.pop(0)
                    self._send(self._last_setpoint)
                    continue
                cands = [c for c in ((self.up.next_due_s() if self.up is not None else None),
                                     reps[0] if reps else None) if c is not None]
                chunk = left
                if cands and min(cands) < now + left * self.step_s - 1e-9:
                    chunk = min(left, max(1, math.ceil((min(cands) - now) / self.step_s - 1e-9)))
                done = self.coord.step(chunk)
                self.sim_time_s = next(iter(done.values())).sim_time_us / 1e6
                left -= chunk
            if self.up is not None:
                self._flush_up(self.sim_time_s)
        self.drain()

    def close(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        if self.coord is not None:
            self.coord.close()
        self.conn.close()
