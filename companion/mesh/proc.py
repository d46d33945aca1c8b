"""Common shell of the mission processes (world, MUAV, companions): CLI arguments, one zenoh
client session, a :class:`~companion.mesh.inbox.CycleInbox` fed by validated subscriptions,
presence, liveliness, stop on SIGTERM / SIGINT or when the parent process is gone."""

from __future__ import annotations

import argparse
import os
import threading
import time

from companion.constants import PROCESS_STOP_GRACE_S
from companion.lifecycle import StopSignals, die_with_parent, register_cleanup
from companion.linkfaults import ReceiveFaults
from companion.mesh import codec
from companion.mesh.inbox import CycleInbox
from companion.mesh.keys import Keys
from companion.mesh.security import MeshSecurity
from companion.mesh.session import (
    DEFAULT_LEASE_MS,
    MeshNode,
    PresenceTracker,
    open_session,
)
from companion.recorder import DEFAULT_CHUNK_ROWS, ChunkedRecord
from companion.scenario import prepare_scenario
from companion.mesh.lockstep import CYCLE_BUDGET_S, FINISHED_BY, RateLimitedLog, WaitStats, budget_left_s
from companion.usage import UsageError, add_log_level_arg, setup_logging

#: Lockstep: how long a process waits for a cycle's messages before it gives up (wall s, all the
#: waits of one cycle together: companion.mesh.lockstep.CYCLE_BUDGET_S).
LOCKSTEP_WAIT_S: float = CYCLE_BUDGET_S
#: Inbox kinds that travel over an impaired Zenoh flow (issue 8; companion.linkfaults).
#: Real time (issue 13 item 2): a process this many cycles behind the newest TICK it received (it
#: was stalled: SIGSTOP, swapped out) skips to that TICK instead of replaying the missed cycles
#: (their ticks beyond the inbox's MAX_CYCLES_AHEAD were dropped anyway); counted, logged.
REALTIME_CATCH_UP_CYCLES: int = 2
#: Real time: the TICK wait re-checks for a catch-up this often (wall s)
REALTIME_TICK_SLICE_S: float = 1.0
FLOW_OF_KIND: dict[str, str] = {"state": "states", "report": "reports", "vfts0": "vfts", "vfts1": "vfts",
                                "vfts2": "vfts", "obstacle": "obstacles", "detections": "detections"}


def add_common_args(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    ap.add_argument("--scenario", default="fixedwing", help="scenario name or TOML path (default %(default)s)")
    ap.add_argument("--mission", default="m0", help="mission name in the key expressions (default %(default)s)")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help="zenoh router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ap.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS, help="zenoh lease (default %(default)s ms)")
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    ap.add_argument("--duration", type=float, default=None, help="fly only this many seconds of the scenario")
    ap.add_argument("--dt", type=float, default=None, help="override the guidance period dt_s (s)")
    ap.add_argument("--uavs", type=int, default=None, help="fly only the first N UAVs of the scenario")
    ap.add_argument("--follower", choices=("policy", "deadbeat", "pd"), default=None,
                    help="override the scenario's path follower (AWPF policy, the analytic law or the tuned PD)")
    ap.add_argument("--labels", choices=("truth-index", "label-free"), default=None,
                    help="override the scenario's [sensing] labels (issue 14: label-free = unlabelled detections)")
    ap.add_argument("--run-dir", default=None, help="folder for this process's record")
    ap.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone")
    ap.add_argument("--record-chunk", type=int, default=DEFAULT_CHUNK_ROWS, metavar="N",
                    help="crash-consistent record: one chunk file per N cycles (default %(default)s)")
    ap.add_argument("--mesh-security", default=None, metavar="FILE",
                    help="TLS + user/password settings of this process (companion.mesh.security, "
                         "`skyweave mission run --secure` writes RUN/security/<principal>.json); "
                         "--connect endpoints are then tls/host:port")
    add_log_level_arg(ap)
    return ap


def kind_of(msg) -> str:
    if isinstance(msg, codec.VftsMsg):
        return f"vfts{msg.slot}"
    if isinstance(msg, codec.DoneMsg):
        return f"done:{msg.role}"
    return {codec.StateMsg: "state", codec.ReportsMsg: "report", codec.EchoMsg: "echo",
            codec.ObstaclesMsg: "obstacle", codec.TickMsg: "tick", codec.DetectionsMsg: "detections"}[type(msg)]


def sender_of(msg) -> int:
    for a in ("uav_id", "sender_id"):
        if hasattr(msg, a):
            return int(getattr(msg, a))
    return 0


class MeshProcess:
    """``role`` / ``ident`` on the mesh; ``subscribe(key)`` routes messages into ``self.inbox``."""

    def __init__(self, role: str, ident: int, args) -> None:
        self.args = args
        self.role, self.ident = role, int(ident)
        self.stop = threading.Event()
        self.node = None
        self.presence = None
        self.inbox = CycleInbox()
        self._finished = False
        self._loop_started = False
        # stop signals first: a SIGTERM during start-up ends the process at once (lifecycle)
        self.signals = StopSignals(self._stop_requested, PROCESS_STOP_GRACE_S)
        register_cleanup(self.finish)
        die_with_parent(args.parent_pid)
        setup_logging(getattr(args, "log_level", "info"))
        self.scn = prepare_scenario(args)
        name = "world" if role == "world" else "muav" if role == "muav" else f"uav{self.ident}"
        self.record = ChunkedRecord(args.run_dir, name, getattr(args, "record_chunk", DEFAULT_CHUNK_ROWS))
        self.rows: dict[str, list] = {}
        self.events = self.record.events        #: event dicts, also appended to <name>.events.jsonl
        self.keys = Keys(args.mission)
        if not args.connect:
            raise UsageError("--connect", "an ENDPOINT is required (the launcher's router)")
        security = None
        if getattr(args, "mesh_security", None):

            security = MeshSecurity.from_file(args.mesh_security)
        self.node = MeshNode(self.keys, open_session("client", connect=args.connect, lease_ms=args.lease_ms,
                                                     security=security))
        self.presence = PresenceTracker(self.keys, self.node.session, on_change=self._presence_changed)
        #: (join / leave, role, id, time.monotonic() of this host: comparable between processes on one host)
        self.presence_log: list[tuple[str, str, int, float]] = []
        if args.parent_pid is not None:
            threading.Thread(target=self._watch_parent, args=(args.parent_pid,), daemon=True).start()
        # issue 8: the impaired view of the incoming Zenoh flows (companions and the MUAV; the world
        # is the referee and sees everything). None: no impairment, the inbox as it is.
        self.rx_faults = None
        self.now_s = 0.0                    #: mission time of the current cycle (its TICK)
        self._delivered: dict[tuple[str, int], dict[int, object]] = {}
        self._raw_seen: dict[tuple[str, int], set[int]] = {}
        #: newest message delivered per (kind, sender) (by cycle): the failsafes' last known values
        self.latest: dict[tuple[str, int], object] = {}
        self.fault_decode_drops = 0
        self._newest_tick = None            #: newest TickMsg received (any cycle; route)
        #: realtime: cycles skipped after a stall (wait_tick) and the number of such catch-ups
        self.catch_up = {"cycles_skipped": 0, "catch_ups": 0}
        if role in ("companion", "muav"):

            rf = ReceiveFaults(self.scn.link_impairments, self.scn.seed, "muav" if role == "muav" else
                               f"uav{self.ident}")
            self.rx_faults = rf if rf.active else None
        # issue 11 item 3: bounded, counted, named waits (companion.mesh.lockstep)
        self.wait_stats = WaitStats()
        self._wlog = RateLimitedLog()
        self._cycle_end: float | None = None        #: time.monotonic() at which this cycle's budget ends
        self._finished_by: dict[str, str] = {}
        self.ticks_skipped = 0                      #: realtime: stale cycles skipped (wait_tick)
        if role == "companion":                     # the MUAV's and the world's DONE end their cycle
            self.subscribe_finish("muav")
            self.subscribe_finish("world")

    def _stop_requested(self) -> None:
        self.stop.set()
        self.inbox.wake()

    def _presence_changed(self, role: str, ident: int, alive: bool) -> None:
        self.presence_log.append(("join" if alive else "leave", role, ident, time.monotonic()))
        self.inbox.wake()

    def _watch_parent(self, pid: int) -> None:
        while not self.stop.is_set():
            try:
                os.kill(pid, 0)
            except OSError:
                self.stop.set()
                self.inbox.wake()
                return
            time.sleep(0.5)

    def route(self, msg, key: str) -> None:
        if isinstance(msg, codec.TickMsg) and (self._newest_tick is None or msg.cycle > self._newest_tick.cycle):
            self._newest_tick = msg         # realtime catch-up after a stall (wait_tick)
        self.inbox.put(kind_of(msg), msg.cycle, sender_of(msg), msg)

    def rejected(self, header: codec.Header, key: str, reason: str) -> None:
        """A payload with a valid header matching its key and a body this process rejects: it
        counts as arrived-but-absent for its (kind, cycle, sender) (logged, rate-limited)."""
        if self.inbox.reject(header.inbox_kind, header.cycle, header.sender_id):
            self.wait_stats.rejected_payloads += 1
        self._wlog.warn(f"reject {header.inbox_kind}", f"rejected {header.inbox_kind} cycle {header.cycle} from "
                                                       f"{header.sender_id} on {key}: {reason}")

    def subscribe(self, key: str) -> None:
        self.node.subscribe(key, self.route, on_reject=self.rejected)

    def subscribe_finish(self, role: str) -> None:
        """Subscribe to ``role``'s DONE and let it end the waits of the kinds it sends
        (:data:`companion.mesh.lockstep.FINISHED_BY`)."""
        self.subscribe(self.keys.world_done if role == "world" else self.keys.muav_done)
        for kind, done in FINISHED_BY.items():
            if done == f"done:{role}":
                self._finished_by[kind] = done

    def alive(self) -> None:
        self.node.declare_alive(self.role, self.ident)

    def companions(self) -> set[int]:
        return set(self.presence.present("companion")) & set(self.scn.uav_ids)

    def wait(self, kind: str, cycle: int, expected, timeout_s: float | None = None):
        """``(messages of (kind, cycle) by sender, complete)``. ``complete``: every expected sender's
        message reached this process. With link impairments (issue 8) the messages are those the
        impaired links delivered by this cycle's time (a subset; ``complete`` still says whether
        the raw messages all arrived, so lockstep never waits for a packet the link dropped).

        Bounded (issue 11 item 3): ``timeout_s`` if given, else what is left of this cycle's
        lockstep budget (:data:`companion.mesh.lockstep.CYCLE_BUDGET_S` from its TICK). A sender
        whose payload was rejected, or that finished the cycle without sending (its DONE is in,
        :data:`~companion.mesh.lockstep.FINISHED_BY`), is absent and not waited for; a wait that
        gives up is logged with the missing senders and keys and counted
        (:attr:`wait_stats`); either way the cycle goes on as with a message lost on a link."""
        lockstep = getattr(self.args, "clock", "lockstep") == "lockstep"
        t = budget_left_s(self._cycle_end if lockstep else None, timeout_s, LOCKSTEP_WAIT_S)
        o = self.inbox.wait_outcome(kind, cycle, expected, t, stop=self.stop.is_set,
                                    finished_by=self._finished_by.get(kind))
        self.wait_stats.note(o, self.keys, self._wlog)
        msgs, ok = o.messages, o.complete
        self._raw_seen[(kind, cycle)] = set(msgs) | set(o.rejected)
        if self.rx_faults is not None and kind in FLOW_OF_KIND:
            msgs = self._impaired(kind, cycle, msgs)
        for s, m in msgs.items():
            self._note_latest(kind, s, m)
        return msgs, ok

    def raw_seen(self, kind: str, cycle: int) -> set[int]:
        """Senders whose (kind, cycle) message reached this process (before impairment)."""
        return set(self._raw_seen.get((kind, cycle), ()))

    def _note_latest(self, kind: str, sender: int, msg) -> None:
        old = self.latest.get((kind, sender))
        if old is None or msg.cycle >= old.cycle:
            self.latest[(kind, sender)] = msg

    def _impaired(self, kind: str, cycle: int, msgs: dict) -> dict:
        """Run this cycle's raw messages through their links (submit at ``now_s``) and return the
        (kind, cycle) messages delivered by ``now_s``; deliveries of other kinds / older cycles
        are kept for their own wait and as last known values."""
        rf = self.rx_faults
        flow = FLOW_OF_KIND[kind]
        t = self.now_s
        direct = {}
        for s in sorted(msgs):
            snode = "muav" if flow in ("vfts", "obstacles") else f"uav{s}"
            ch = None if snode == rf.me else rf.channel(flow, snode)
            if ch is None:
                direct[s] = msgs[s]
            else:
                ch.submit(t, codec.encode(msgs[s]))
        for (fl, snode), ch in sorted(rf._ch.items()):
            if fl != flow or ch is None:
                continue
            for d in ch.poll(t):
                key = self._flow_key(flow, snode)
                try:
                    m = codec.decode_for_key(self.keys, key, d.payload)
                except ValueError:      # a corrupted payload the codec catches: dropped, counted
                    self.fault_decode_drops += 1
                    continue
                k2, s2 = kind_of(m), sender_of(m)
                if m.cycle >= cycle:
                    self._delivered.setdefault((k2, m.cycle), {})[s2] = m
                if (k2, m.cycle) != (kind, cycle):
                    self._note_latest(k2, s2, m)
        rf.collect_events()
        out = dict(self._delivered.get((kind, cycle), {}))
        out.update(direct)
        return out

    def _flow_key(self, flow: str, snode: str) -> str:
        k = self.keys
        if flow == "vfts":
            return k.vfts
        if flow == "obstacles":
            return k.obstacle
        uid = int(snode[3:])
        if flow == "detections":
            return k.detections(uid)
        return k.state(uid) if flow == "states" else k.report(uid)

    def fault_events(self) -> list[dict]:
        """Every injected Zenoh fault of this process's incoming links (``FaultEvent.as_dict``)."""
        if self.rx_faults is None:
            return []
        self.rx_faults.collect_events()
        return [e.as_dict() for e in self.rx_faults.events]

    def wait_tick(self, cycle: int, timeout_s: float = 600.0):
        """TICK(``cycle``), or None (the wait gave up). The caller continues with the returned tick's
        ``cycle``. Real time: a process with :attr:`REALTIME_SKIP_AHEAD` (the MUAV, the companions)
        that fell behind the wall clock skips to the present (:meth:`_wait_tick_realtime`, issue 12);
        any other (the world) catches up when the newest TICK received is more than
        :data:`REALTIME_CATCH_UP_CYCLES` ahead of ``cycle`` (a stall; issue 13), the wait sliced
        (:data:`REALTIME_TICK_SLICE_S`). Both count into :attr:`catch_up`. Lockstep never skips."""
        realtime = getattr(self.args, "clock", "lockstep") == "realtime"
        if realtime and self.REALTIME_SKIP_AHEAD:
            tick = self._wait_tick_realtime(cycle, timeout_s)
        else:
            tick = self._wait_tick_catch_up(cycle, timeout_s, realtime)
        if tick is not None:
            self.now_s = float(tick.time_s)
            self._cycle_end = time.monotonic() + LOCKSTEP_WAIT_S
        return tick

    def _wait_tick_catch_up(self, cycle: int, timeout_s: float, realtime: bool):
        """Issue 13's wait (see :meth:`wait_tick`): in real time, catch up after a stall."""
        end = time.monotonic() + timeout_s
        while True:
            newest = self._newest_tick
            if realtime and newest is not None and newest.cycle > cycle + REALTIME_CATCH_UP_CYCLES:
                self.catch_up["cycles_skipped"] += newest.cycle - cycle
                self.catch_up["catch_ups"] += 1
                self._wlog.warn("catch-up", f"{self.role} {self.ident}: {newest.cycle - cycle} cycles behind the "
                                            f"launcher's TICK (stalled): skipping from cycle {cycle} to {newest.cycle}")
                self.forget_before(newest.cycle)
                cycle = newest.cycle
            left = end - time.monotonic()
            msgs, ok = self.wait("tick", cycle, lambda: {0},
                                 max(min(left, REALTIME_TICK_SLICE_S), 0.0) if realtime else timeout_s)
            if ok or not realtime or left <= REALTIME_TICK_SLICE_S or self.stop.is_set():
                break
        return msgs.get(0) if ok else None

    #: real time only: skip stale TICKs when behind (the MUAV and the companions; the world, the
    #: referee, keeps every cycle)
    REALTIME_SKIP_AHEAD: bool = False

    def _wait_tick_realtime(self, cycle: int, timeout_s: float):
        """Issue 12 (a realtime MUAV fell out of step under load): a process slower than the wall
        clock for a while must not work through stale cycles, nor wait for a TICK its inbox
        dropped as more than ``MAX_CYCLES_AHEAD`` ahead (that wait never ended: the process stayed
        out of step for good). Each slice of one period it checks the newest TICK offered; if it
        is past ``cycle`` it jumps there (or to the next one when that TICK was dropped, moving the
        inbox's window so it is kept), counting the skipped cycles (:attr:`ticks_skipped`, in the
        record's ``mesh`` counters) and logging once per ``RateLimitedLog`` period. Bounded by
        ``timeout_s`` in all."""
        end = time.monotonic() + float(timeout_s)
        slice_s = max(float(self.scn.dt_s), 0.05)
        while True:
            newest = self.inbox.newest_offered("tick")
            if cycle > 0 and newest is not None and newest > cycle:
                target = newest if self.inbox.get("tick", newest) else newest + 1
                self.ticks_skipped += target - cycle
                self.catch_up["cycles_skipped"] += target - cycle
                self.catch_up["catch_ups"] += 1
                self._wlog.warn("tick skip", f"behind the wall clock: skipped cycles {cycle}..{target - 1} "
                                             f"({self.ticks_skipped} in all), on at cycle {target}")
                self.forget_before(target)
                cycle = target
            left = end - time.monotonic()
            o = self.inbox.wait_outcome("tick", cycle, lambda: {0}, min(slice_s, max(left, 0.0)),
                                        stop=self.stop.is_set)
            if o.complete or left <= slice_s or self.stop.is_set():
                msgs, ok = self.wait("tick", cycle, lambda: {0}, 0.0)     # bookkeeping (immediate)
                return msgs.get(0) if ok else None

    def done(self, cycle: int, time_s: float) -> None:
        key = {"world": self.keys.world_done, "muav": self.keys.muav_done}.get(self.role) or \
            self.keys.uav_done(self.ident)
        self.node.publish(key, codec.DoneMsg(self.role, self.ident, cycle, time_s, self.node.take_sent(cycle)))

    def run_cycles(self, cycle) -> int:
        """The shared tick loop of the world and the MUAV.

        Waits for every companion, then per mission tick ``k``: waits for the
        tick (``n_steps == 0`` ends the mission), gathers the companions'
        states (bounded by 0.6 of a cycle in real time, by the lockstep wait
        otherwise), calls ``cycle(k, t, states, wait_s)``, announces done and
        forgets older messages. ``save()`` and ``close()`` always run.
        """
        k = 0
        realtime = self.args.clock == "realtime"
        self.presence.wait_for("companion", self.scn.uav_ids, timeout_s=60.0)
        self.start_loop()
        try:
            while not self.stop.is_set():
                tick = self.wait_tick(k)
                if tick is None or tick.n_steps == 0:
                    break
                k = int(tick.cycle)         # realtime: may have skipped ahead (wait_tick)
                wait_s = 0.6 * self.scn.dt_s if realtime else None
                states, _ = self.wait("state", k, self.companions, wait_s)
                cycle(k, tick.time_s, states, wait_s)
                self.checkpoint()
                self.done(k, tick.time_s)
                self.forget_before(k)
                k += 1
        finally:
            self.finish()
        return self.signals.exit_status(0)

    def forget_before(self, cycle: int) -> None:
        """Drop the messages of cycles before ``cycle`` (raw and delivered; last known values stay)."""
        self.inbox.forget_before(cycle)
        for store in (self._delivered, self._raw_seen):
            for key in [key for key in store if key[1] < cycle]:
                del store[key]

    def start_loop(self) -> None:
        """Start-up is over: from now on a stop signal lets the loop end and save."""
        self._loop_started = True
        self.signals.running = True

    def checkpoint(self) -> None:
        """After a cycle: write every whole chunk of the rows not yet on disk (crash-consistent
        record, :mod:`companion.recorder`). A full disk raises :class:`~companion.recorder.DiskFull`
        (the process then stops: what is on disk stays valid)."""
        self.record.flush(self.rows)

    def save(self) -> None:  # overridden by processes that keep a record
        pass

    def finish(self) -> None:
        """Save the record and close the session, once, whatever ended the process (the loop's
        ``finally``, an exception at start-up through :func:`companion.lifecycle.run_guarded`)."""
        if self._finished:
            return
        self._finished = True
        self.signals.saving = True
        try:
            if self.node is not None and self._loop_started:    # a start-up failure has no record
                self.save()
        finally:
            self.close()

    def write_record(self, name: str, arrays: dict, summary: dict) -> None:
        """The final record (:meth:`companion.recorder.ChunkedRecord.close`): ``<run_dir>/<name>.npz``
        (the per-cycle rows plus ``arrays``) and ``<name>.json`` (``summary`` plus the mesh
        counters, presence log and CPU time), atomically. No-op without ``--run-dir``."""
        summary = {**summary, "mesh": self.mesh_counters(), "presence": self.presence_log,
                   "cpu_s": time.process_time(), "faults": self.fault_events(),
                   "fault_decode_drops": self.fault_decode_drops, "stop_signal": self.signals.signum}
        self.record.close(self.rows, summary, arrays)

    def mesh_counters(self) -> dict:
        """The record's ``mesh`` counters: received / dropped payloads (by reason), the inbox's
        bound drops and rejected marks, and the lockstep waits' absences and timeouts."""
        return {**self.node.counter.as_dict(), "callback_errors": self.node.callback_errors,
                "catch_up": dict(self.catch_up), "ticks_skipped": self.ticks_skipped,
                "inbox": self.inbox.counters.as_dict(), "lockstep": self.wait_stats.as_dict(),
                "traffic": self.node.traffic.as_dict()}

    def close(self) -> None:
        if self.presence is not None:
            self.presence.close()
        if self.node is not None:
            self.node.close()
