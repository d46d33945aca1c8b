"""Common shell of the mission processes (world, MUAV, companions): CLI arguments, one zenoh
client session, a :class:`~companion.mesh.inbox.CycleInbox` fed by validated subscriptions,
presence, liveliness, stop on SIGTERM / SIGINT or when the parent process is gone."""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from companion.mesh import codec
from companion.mesh.inbox import CycleInbox
from companion.mesh.keys import Keys
from companion.mesh.session import DEFAULT_LEASE_MS, MeshNode, PresenceTracker, open_session

#: Lockstep: how long a process waits for a cycle's messages before it gives up (wall s).
LOCKSTEP_WAIT_S: float = 20.0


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
    ap.add_argument("--run-dir", default=None, help="folder for this process's record")
    ap.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone")
    ap.add_argument("--mesh-security", default=None, metavar="FILE",
                    help="TLS + user/password settings of this process (companion.mesh.security, "
                         "`skyweave mission run --secure` writes RUN/security/<principal>.json); "
                         "--connect endpoints are then tls/host:port")
    return ap


def kind_of(msg) -> str:
    if isinstance(msg, codec.VftsMsg):
        return f"vfts{msg.slot}"
    if isinstance(msg, codec.DoneMsg):
        return f"done:{msg.role}"
    return {codec.StateMsg: "state", codec.ReportsMsg: "report", codec.EchoMsg: "echo",
            codec.ObstaclesMsg: "obstacle", codec.TickMsg: "tick"}[type(msg)]


def sender_of(msg) -> int:
    for a in ("uav_id", "sender_id"):
        if hasattr(msg, a):
            return int(getattr(msg, a))
    return 0


class MeshProcess:
    """``role`` / ``ident`` on the mesh; ``subscribe(key)`` routes messages into ``self.inbox``."""

    def __init__(self, role: str, ident: int, args) -> None:
        from companion.mission.launcher import prepare_scenario

        self.args = args
        self.role, self.ident = role, int(ident)
        self.scn = prepare_scenario(args)
        self.keys = Keys(args.mission)
        if not args.connect:
            raise ValueError("--connect ENDPOINT is required (the launcher's router)")
        security = None
        if getattr(args, "mesh_security", None):
            from companion.mesh.security import MeshSecurity

            security = MeshSecurity.from_file(args.mesh_security)
        self.node = MeshNode(self.keys, open_session("client", connect=args.connect, lease_ms=args.lease_ms,
                                                     security=security))
        self.inbox = CycleInbox()
        self.presence = PresenceTracker(self.keys, self.node.session, on_change=self._presence_changed)
        self.stop = threading.Event()
        #: (join / leave, role, id, time.monotonic() of this host: comparable between processes on one host)
        self.presence_log: list[tuple[str, str, int, float]] = []
        signal.signal(signal.SIGTERM, lambda *a: self.stop.set())
        signal.signal(signal.SIGINT, lambda *a: self.stop.set())
        if args.parent_pid is not None:
            threading.Thread(target=self._watch_parent, args=(args.parent_pid,), daemon=True).start()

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
        self.inbox.put(kind_of(msg), msg.cycle, sender_of(msg), msg)

    def subscribe(self, key: str) -> None:
        self.node.subscribe(key, self.route)

    def alive(self) -> None:
        self.node.declare_alive(self.role, self.ident)

    def companions(self) -> set[int]:
        return set(self.presence.present("companion")) & set(self.scn.uav_ids)

    def wait(self, kind: str, cycle: int, expected, timeout_s: float | None = None):
        t = LOCKSTEP_WAIT_S if timeout_s is None else timeout_s
        return self.inbox.wait(kind, cycle, expected, t, stop=self.stop.is_set)

    def wait_tick(self, cycle: int, timeout_s: float = 600.0):
        msgs, ok = self.wait("tick", cycle, lambda: {0}, timeout_s)
        return msgs.get(0) if ok else None

    def done(self, cycle: int, time_s: float) -> None:
        key = {"world": self.keys.world_done, "muav": self.keys.muav_done}.get(self.role) or \
            self.keys.uav_done(self.ident)
        self.node.publish(key, codec.DoneMsg(self.role, self.ident, cycle, time_s))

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
        try:
            while not self.stop.is_set():
                tick = self.wait_tick(k)
                if tick is None or tick.n_steps == 0:
                    break
                wait_s = 0.6 * self.scn.dt_s if realtime else None
                states, _ = self.wait("state", k, self.companions, wait_s)
                cycle(k, tick.time_s, states, wait_s)
                self.done(k, tick.time_s)
                self.inbox.forget_before(k)
                k += 1
        finally:
            self.save()
            self.close()
        return 0

    def save(self) -> None:  # overridden by processes that keep a record
        pass

    def write_record(self, name: str, arrays: dict, summary: dict) -> None:
        """Write ``<run_dir>/<name>.npz`` (the per-cycle rows plus ``arrays``) and
        ``<name>.json`` (``summary`` plus the mesh counters, presence log and CPU
        time). No-op without ``--run-dir``."""
        if not self.args.run_dir:
            return
        d = Path(self.args.run_dir)
        d.mkdir(parents=True, exist_ok=True)
        np.savez(d / f"{name}.npz", **{k: np.asarray(v) for k, v in self.rows.items()}, **arrays)
        summary = {**summary, "mesh": self.node.counter.as_dict(), "presence": self.presence_log,
                   "cpu_s": time.process_time()}
        (d / f"{name}.json").write_text(json.dumps(summary, indent=1, default=float))

    def close(self) -> None:
        self.presence.close()
        self.node.close()
