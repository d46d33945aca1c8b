"""Benchmarks of the SITL autopilot through MAVLink (logic behind scripts/bench_lockstep.py
and scripts/bench_autopilot_mavlink.py).

Everything runs a real ``sitl.autopilot`` OS process (JSBSim, UDP on 127.0.0.1)
in lockstep, driven by :class:`sitl.client.SitlClient`.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass

import numpy as np

from companion.setpoint import AccelSetpointTracker
from sitl.autopilot import AutopilotProcess
from sitl.client import (
    SitlClient,
    SitlProcess,
    accel_controller,
    connect_lockstep,
    free_port_pair,
    horizontal_axes,
)
from sitl.clock import LockstepCoordinator
from sitl.jsbsim_flight import JsbsimFlight, raw_step_rate
from sitl.mavlink_surface import (
    MODE_GUIDED,
    AutopilotSurface,
    GuidedSetpoint,
    SurfaceConfig,
    mavlink,
)

RATE_HZ = 120.0


@dataclass(frozen=True)
class SpeedRow:
    config: str
    sim_s: float
    wall_s: float           # median over repeats
    factor: float           # sim_s / wall_s
    steps_per_s: float
    frac_of_raw: float      # steps_per_s / raw JSBSim steps per s
    repeats: int


#: What the scripted companion of the speed benchmark decodes (the rest streams but is skipped).
COMPANION_WANTED = {"ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT", "STATUSTEXT", "COMMAND_ACK"}


def _guided_process(extra: list[str] | None = None, wanted: set[str] | None = None) -> tuple[SitlProcess, SitlClient]:
    proc = SitlProcess(extra_args=["--armed"] + list(extra or [])).start()
    try:
        c = connect_lockstep(proc, wanted=wanted)
        c.set_mode("GUIDED")
        return proc, c
    except Exception:
        proc.stop()
        raise


def scripted_run(sim_s: float, chunk_steps: int, extra: list[str] | None = None,
                 wanted: set[str] | None = COMPANION_WANTED) -> tuple[float, dict]:
    """One process + scripted client: a setpoint per grant (a slow bank weave), telemetry drained
    (all default streams are sent; the client decodes ``wanted``, None = everything).

    Returns (wall seconds of the lockstep loop, the process's stats).
    """
    proc, c = _guided_process(extra, wanted)
    try:
        n = int(round(sim_s * RATE_HZ / chunk_steps))
        period = max(1, int(round(8.0 * RATE_HZ / chunk_steps)))
        t0 = time.perf_counter()
        for k in range(n):
            c.attitude_target(math.radians(20.0) * math.sin(2 * math.pi * k / period), math.radians(3.0), 0.5)
            c.step(chunk_steps)
        wall = time.perf_counter() - t0
        c.close()
    finally:
        proc.stop()
    stats = proc.stats()
    proc.cleanup()
    return wall, stats


def in_process_loop_rate(n_steps: int = 6000) -> float:
    """Steps/s of the autopilot loop (JSBSim + inner loops + MAVLink surface, telemetry encoded
    and sent to one UDP peer) in this process, without lockstep or a client: the autopilot's own cost."""
    import socket


    s = AutopilotSurface(SurfaceConfig(armed=True, initial_mode=MODE_GUIDED))
    f = JsbsimFlight((0.0, 0.0, 100.0), 0.0, 25.0, 1.0 / RATE_HZ, params=s.params)
    s.params.set("GUID_TIMEOUT", 60.0)  # fly one attitude setpoint, as the lockstep rows do
    s.setpoint = GuidedSetpoint(math.radians(20.0), math.radians(3.0), 0.5, 0)
    port = free_port_pair()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    p = AutopilotProcess(f, s, mav_port=port, lockstep_port=port + 1)
    p.peers[sink.getsockname()] = 0.0
    try:
        t0 = time.perf_counter()
        p.run_steps(n_steps)
        return n_steps / (time.perf_counter() - t0)
    finally:
        p.close()
        sink.close()


def multi_instance_run(n_instances: int, sim_s: float, chunk_steps: int) -> float:
    """N SITL processes under one coordinator, a setpoint to each per grant; returns wall seconds."""

    procs = [SitlProcess(instance=i, extra_args=["--armed"]).start() for i in range(n_instances)]
    clients: list[SitlClient] = []
    try:
        for p in procs:
            c = SitlClient(p.port, sysid=p.sysid, timeout_s=30.0, wanted=COMPANION_WANTED)
            clients.append(c)
            deadline = time.monotonic() + 60.0
            while c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                            timeout_s=0.5) is None:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"SITL instance {p.sysid - 1} did not answer")
                c.hello()
            c.set_mode("GUIDED")
        with LockstepCoordinator([("127.0.0.1", p.lockstep_port) for p in procs], timeout_s=30.0) as coord:
            n = int(round(sim_s * RATE_HZ / chunk_steps))
            t0 = time.perf_counter()
            for k in range(n):
                for i, c in enumerate(clients):
                    c.attitude_target(math.radians(20.0) * math.sin(2 * math.pi * k / 80 + i), math.radians(3.0), 0.5)
                coord.step(chunk_steps)
                for c in clients:
                    c.drain()
            return time.perf_counter() - t0
    finally:
        for c in clients:
            c.close()
        for p in procs:
            p.stop()
            p.cleanup()


def lockstep_speed(sim_s: float = 60.0, chunks=(1, 6, 12, 60), repeats: int = 3, progress=None) -> tuple[float, list[SpeedRow], dict]:
    """Realtime factor of one SITL process + scripted client per grant size; the raw JSBSim rate.

    Returns (raw JSBSim steps/s measured in this run, rows, stats of the last run).
    """
    raw = statistics.median(raw_step_rate(20000, RATE_HZ) for _ in range(3))
    loop = statistics.median(in_process_loop_rate() for _ in range(3))
    rows = [SpeedRow("autopilot loop in-process (JSBSim + loops + MAVLink encode/send), no lockstep",
                     0.0, 0.0, loop / RATE_HZ, loop, loop / raw, 3)]
    stats: dict = {}
    configs = [(chunk, COMPANION_WANTED) for chunk in chunks] + [(chunks[-1], None)]
    for chunk, wanted in configs:
        walls = []
        for _ in range(repeats):
            w, stats = scripted_run(sim_s, chunk, wanted=wanted)
            walls.append(w)
            if progress is not None:
                progress.update(1)
        wall = statistics.median(walls)
        sps = sim_s * RATE_HZ / wall
        what = "decodes ATTITUDE+LOCAL_POSITION_NED" if wanted else "decodes every message"
        rows.append(SpeedRow(f"lockstep, {chunk} step(s)/grant ({1000 * chunk / RATE_HZ:.1f} ms), "
                             f"setpoint each grant, client {what}", sim_s, wall, sim_s / wall, sps, sps / raw,
                             repeats))
    return raw, rows, stats


def realtime_speed(speed: float, wall_s: float = 4.0) -> float:
    """Achieved sim/wall ratio of a ``--clock realtime --speed speed`` process over ``wall_s``
    (a client heartbeat makes it stream; sim time from its SYSTEM_TIME.time_boot_ms)."""
    proc = SitlProcess(clock="realtime", speed=speed).start()
    try:
        c = SitlClient(proc.port, sysid=proc.sysid)
        deadline = time.monotonic() + 30.0
        while c.wait("SYSTEM_TIME", timeout_s=0.5) is None:
            c.hello()
            if time.monotonic() > deadline:
                raise TimeoutError("no SYSTEM_TIME from the realtime process")
        m0 = c.wait("ATTITUDE", timeout_s=5.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < wall_s:
            c.drain()
            time.sleep(0.01)
        m1 = c.wait("ATTITUDE", timeout_s=5.0)
        t1 = time.monotonic()
        c.close()
        return (m1.time_boot_ms - m0.time_boot_ms) / 1000.0 / (t1 - t0)
    finally:
        proc.stop()
        proc.cleanup()


# --------------------------------------------------------------------------- step responses
FAST = ["--param", "SR_LOCAL_POS=50", "--param", "SR_ATTITUDE=50"]


def bank_step(step_deg: float = 30.0) -> dict:
    """30 deg bank step via SET_ATTITUDE_TARGET; returns t, roll (deg), settling time (5 % band)."""
    proc, c = _guided_process(FAST)
    try:
        trim = c.last["ATTITUDE"].pitch
        c.run_for(2.0, 6, each=lambda c: c.attitude_target(0.0, trim, 0.45))
        t0 = c.sim_time_s
        tgt = math.radians(step_deg)
        c.run_for(6.0, 6, each=lambda c: c.attitude_target(tgt, trim + math.radians(2), 0.5))
        c.close()
    finally:
        proc.stop()
        proc.cleanup()
    att = np.array(c.tel.attitude)
    t, roll = att[:, 0] - t0, np.degrees(att[:, 1])
    after = t >= 0
    out = np.nonzero(after & (np.abs(roll - step_deg) > 0.05 * step_deg))[0]
    settle = float(t[out[-1] + 1]) if len(out) else 0.0
    rise = float(t[np.nonzero(after & (roll >= 0.9 * step_deg))[0][0]])
    return {"t": t, "roll_deg": roll, "settle_s": settle, "rise_90_s": rise,
            "overshoot_deg": float(np.max(roll[after]) - step_deg)}


def altitude_hold(duration_s: float = 60.0) -> dict:
    """Level flight for ``duration_s`` with the companion's PD altitude hold through setpoint.py."""
    proc, c = _guided_process(FAST)
    try:
        h0 = c.position_enu()[2]
        t0 = c.sim_time_s
        c.run_for(duration_s, 6, each=accel_controller(
            lambda c, v: np.array([0.0, 0.0, 0.09 * (h0 - c.position_enu()[2]) - 0.45 * v[2]])))
        c.close()
    finally:
        proc.stop()
        proc.cleanup()
    p = np.array([r for r in c.tel.position if r[0] >= t0])
    dev = -p[:, 3] - h0
    return {"t": p[:, 0] - t0, "alt_dev_m": dev, "max_abs_dev_m": float(np.max(np.abs(dev)))}


def accel_response(axis: str, magnitude: float, duration_s: float = 4.0) -> dict:
    """Commanded ENU acceleration (``horizontal``: left of the velocity; ``vertical``: up)
    through setpoint.py; achieved acceleration from LOCAL_POSITION_NED velocity differences."""
    proc, c = _guided_process(FAST)

    def a_fn(c, v):
        return magnitude * horizontal_axes(v)[0] if axis == "horizontal" else np.array([0.0, 0.0, magnitude])


    tracker = AccelSetpointTracker()
    try:
        c.run_for(1.0, 6, each=accel_controller(lambda c, v: np.zeros(3), tracker))
        t0 = c.sim_time_s
        c.run_for(duration_s, 6, each=accel_controller(a_fn, tracker))
        c.close()
    finally:
        proc.stop()
        proc.cleanup()
    p = np.array(c.tel.position)
    t = p[:, 0] - t0
    v = np.c_[p[:, 5], p[:, 4], -p[:, 6]]
    ts, comp, cross = [], [], []
    for tm in np.arange(0.25, duration_s - 0.2, 0.1):
        i1, i2 = np.searchsorted(t, tm - 0.2), np.searchsorted(t, tm + 0.2)
        a = (v[i2] - v[i1]) / (t[i2] - t[i1])
        left, along = horizontal_axes(v[(i1 + i2) // 2])
        ts.append(tm)
        if axis == "horizontal":
            comp.append(float(a @ left))
            cross.append(float(a[2]))
        else:
            comp.append(float(a[2]))
            cross.append(float(a @ left))
    ts = np.array(ts)
    at2 = float(np.interp(2.0, ts, comp))
    return {"t": ts, "achieved": np.array(comp), "cross_axis": np.array(cross), "at_2s": at2,
            "cross_at_2s": float(np.interp(2.0, ts, cross)), "commanded": magnitude,
            "error_pct_at_2s": 100.0 * abs(at2 - magnitude) / magnitude}
