"""Step responses of the JSBSim UAV flown directly by the Skyweave control laws.

Used by ``tests/integration/test_jsbsim_*.py`` and ``scripts/bench_autopilot.py``.
No MAVLink here: the companion-side conversion (:mod:`companion.setpoint`) feeds
the attitude loop (:class:`sitl.control.AttitudeController`) in-process, so these
are the physical/loop figures the MAVLink path can at best reproduce.

Every run is a pure function of its arguments (JSBSim is deterministic).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.envelope import AircraftEnvelope, load_envelope
from companion.setpoint import AccelSetpointTracker, accel_to_attitude_setpoint
from sitl.control import AttitudeController, AttitudeGains
from sitl.jsbsim_sim import InitialCondition, JsbsimSim

#: Columns of a trace array (``Trace.data[:, COL]``).
T_S, ROLL_RAD, PITCH_RAD, ALT_M, AIRSPEED_MPS, VE, VN, VU, ROLL_TGT_RAD, PITCH_TGT_RAD, THROTTLE = range(11)
N_COLS = 11


@dataclass(frozen=True)
class Trace:
    """A flown trajectory: ``data`` ``[N, N_COLS]`` (see the column constants), plus a label."""

    label: str
    data: np.ndarray


def _row(st, roll_t, pitch_t, thr):
    v = st.velocity_enu_mps
    return (st.time_s, st.roll_rad, st.pitch_rad, st.position_enu_m[2], st.airspeed_mps, v[0], v[1], v[2],
            roll_t, pitch_t, thr)


def _new_sim(airspeed_mps: float, rate_hz: float, alt_m: float = 150.0, track_rad: float = 0.0):
    sim = JsbsimSim(rate_hz=rate_hz)
    st = sim.reset(InitialCondition((0.0, 0.0, alt_m), track_rad, airspeed_mps))
    return sim, st


def bank_step(bank_deg: float = 30.0, airspeed_mps: float = 25.0, t_step_s: float = 1.0,
              duration_s: float = 8.0, rate_hz: float = 120.0,
              gains: AttitudeGains = AttitudeGains()) -> Trace:
    """Roll-target step 0 -> ``bank_deg`` at ``t_step_s``; pitch target = trim pitch, trim throttle."""
    sim, st = _new_sim(airspeed_mps, rate_hz)
    ctl = AttitudeController(gains, sim.dt_s)
    tr = sim.trim
    rows = []
    for _ in range(int(round(duration_s * rate_hz))):
        roll_t = math.radians(bank_deg) if st.time_s >= t_step_s - 1e-9 else 0.0
        cmd = ctl.update(roll_t, tr.pitch_rad, tr.throttle, st)
        sim.set_controls(cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        st = sim.step()
        rows.append(_row(st, roll_t, tr.pitch_rad, cmd.throttle))
    return Trace(f"bank step {bank_deg:g} deg at {airspeed_mps:g} m/s", np.array(rows))


def settling_time(trace: Trace, target: float, t_step_s: float, tol: float, col: int = ROLL_RAD) -> float:
    """Time after ``t_step_s`` from which ``|x - target| <= tol`` holds to the end (inf if never)."""
    d = trace.data
    after = d[d[:, T_S] >= t_step_s]
    out = np.abs(after[:, col] - target) > tol
    if not np.any(out):
        return 0.0
    last = int(np.nonzero(out)[0][-1])
    if last == len(after) - 1:
        return math.inf
    return float(after[last + 1, T_S] - t_step_s)


def fly_accel_command(accel_fn, duration_s: float, airspeed_mps: float = 25.0, rate_hz: float = 120.0,
                      setpoint_hz: float = 20.0, envelope: AircraftEnvelope | None = None,
                      gains: AttitudeGains = AttitudeGains(), label: str = "accel",
                      alt_m: float = 150.0, use_tracker: bool = True,
                      tracker_horizon_s: float | None = None) -> Trace:
    """Fly ``accel_fn(state, t0_state) -> a_enu [3]`` through companion.setpoint + the attitude loop.

    The setpoint is recomputed at ``setpoint_hz`` (as the companion would send
    SET_ATTITUDE_TARGET) from the current velocity and heading, by
    :class:`companion.setpoint.AccelSetpointTracker` (``use_tracker``, default)
    or the memoryless :func:`companion.setpoint.accel_to_attitude_setpoint`;
    the attitude loop runs at the simulation rate.
    """
    env = envelope if envelope is not None else load_envelope()
    sim, st = _new_sim(airspeed_mps, rate_hz, alt_m)
    st0 = st
    ctl = AttitudeController(gains, sim.dt_s, trim_alpha_fn=env.trim_alpha_at, trim_airspeed_mps=airspeed_mps,
                             trim_throttle=sim.trim.throttle)
    every = max(1, int(round(rate_hz / setpoint_hz)))
    tracker = AccelSetpointTracker(env) if tracker_horizon_s is None else \
        AccelSetpointTracker(env, horizon_s=tracker_horizon_s)
    rows = []
    sp = None
    for k in range(int(round(duration_s * rate_hz))):
        if k % every == 0:
            a = np.asarray(accel_fn(st, st0), dtype=np.float64)
            if use_tracker:
                sp = tracker.update(st.time_s, a, st.velocity_enu_mps, st.yaw_rad)
            else:
                sp = accel_to_attitude_setpoint(a, st.velocity_enu_mps, st.yaw_rad, env)
        cmd = ctl.update(sp.roll_rad, sp.pitch_rad, sp.thrust, st)
        sim.set_controls(cmd.aileron, cmd.elevator, cmd.rudder, cmd.throttle)
        st = sim.step()
        rows.append(_row(st, sp.roll_rad, sp.pitch_rad, sp.thrust))
    return Trace(label, np.array(rows))


def left_unit(v_enu) -> np.ndarray:
    """Horizontal unit vector 90 deg to the left of the ENU velocity's track."""
    chi = math.atan2(v_enu[1], v_enu[0])
    return np.array([-math.sin(chi), math.cos(chi), 0.0])


def along_unit(v_enu) -> np.ndarray:
    """Horizontal unit vector along the ENU velocity's track."""
    chi = math.atan2(v_enu[1], v_enu[0])
    return np.array([math.cos(chi), math.sin(chi), 0.0])


def accel_command(lateral_mps2: float = 0.0, vertical_mps2: float = 0.0, along_mps2: float = 0.0):
    """An ``accel_fn`` holding a lateral (left +), vertical (up +) and along-track command."""
    def fn(st, _st0):
        v = st.velocity_enu_mps
        return lateral_mps2 * left_unit(v) + along_mps2 * along_unit(v) + np.array([0.0, 0.0, vertical_mps2])
    return fn


def achieved_components(trace: Trace, t_from_s: float, t_to_s: float) -> tuple[float, float, float]:
    """Mean (lateral, vertical, along-track) acceleration over [t_from, t_to], m/s^2.

    Finite differences of the ENU velocity, projected at each step on the
    left / up / along unit vectors of the current track.
    """
    d = trace.data
    vel = d[:, [VE, VN, VU]]
    t = d[:, T_S]
    acc = np.gradient(vel, t, axis=0)
    m = (t >= t_from_s) & (t <= t_to_s)
    lat, up, al = [], [], []
    for a, v in zip(acc[m], vel[m]):
        lat.append(a @ left_unit(v))
        up.append(a[2])
        al.append(a @ along_unit(v))
    return float(np.mean(lat)), float(np.mean(up)), float(np.mean(al))


def altitude_hold_command(kp: float = 0.4, kd: float = 0.9, kv: float = 0.3):
    """Companion-side level-flight law: a_z = kp (h0 - h) - kd v_z, a_along = kv (V0 - V)."""
    def fn(st, st0):
        v = st.velocity_enu_mps
        az = kp * (st0.position_enu_m[2] - st.position_enu_m[2]) - kd * v[2]
        return kv * (st0.airspeed_mps - st.airspeed_mps) * along_unit(v) + np.array([0.0, 0.0, az])
    return fn


def raw_step_rate(n_steps: int = 24000, rate_hz: float = 120.0) -> float:
    """JSBSim steps per wall-clock second for the trimmed UAV, no control, no records."""
    sim, _ = _new_sim(25.0, rate_hz)
    sim.set_controls(throttle=sim.trim.throttle)
    t0 = time.perf_counter()
    sim.step_raw(n_steps)
    return n_steps / (time.perf_counter() - t0)


def raw_step_cpu_rate(n_steps: int = 24000, rate_hz: float = 120.0) -> float:
    """JSBSim steps per CPU second (``time.process_time``: user + system of this process) for the
    trimmed UAV, no control, no records: the load-insensitive cost of the physics alone."""
    sim, _ = _new_sim(25.0, rate_hz)
    sim.set_controls(throttle=sim.trim.throttle)
    t0 = time.process_time()
    sim.step_raw(n_steps)
    return n_steps / (time.process_time() - t0)


# --------------------------------------------------------------------------
# benchmark (scripts/bench_autopilot.py, skyweave bench-autopilot)
# --------------------------------------------------------------------------

BENCH_DOC = """Step responses of the JSBSim UAV under the Skyweave control laws (no MAVLink).

Prints a table of the issue-4 figures measured directly on the physics and the
loops (30 deg bank step settling, 60 s level-flight altitude hold, commanded
accelerations achieved after 2 s, determinism) and the raw JSBSim step rate,
and writes a PNG plot. The MAVLink path (SITL process + pymavlink client) can
at best reproduce these figures."""

ACCEL_CASES = [  # (lateral left +, vertical up +, along-track +), m/s^2
    (2.0, 0.0, 0.0), (-3.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (2.0, 0.8, 0.0),
    (0.0, 0.0, 0.5), (0.0, 0.0, -0.5), (1.5, 0.5, 0.3),
]


def main(argv: list[str] | None = None) -> int:
    """``scripts/bench_autopilot.py`` / ``skyweave bench-autopilot``: table + PNG."""
    from tqdm import tqdm  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="bench_autopilot", description=BENCH_DOC,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/bench_autopilot", help="output folder for the PNG")
    ap.add_argument("--quick", action="store_true", help="one airspeed, fewer repetitions")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    speeds = [25.0] if args.quick else [22.5, 25.0, 30.0]
    reps = 1 if args.quick else 3
    jobs = len(speeds) * (1 + len(ACCEL_CASES)) + 2 + reps
    bar = tqdm(total=jobs, desc="bench_autopilot")

    lines = ["| test | airspeed m/s | requirement | measured | met |", "|---|---|---|---|---|"]
    bank_traces, accel_traces = {}, {}
    for v in speeds:
        tr = bank_step(30.0, v, t_step_s=1.0, duration_s=8.0)
        bank_traces[v] = tr
        ts = settling_time(tr, math.radians(30.0), 1.0, math.radians(1.5))
        ts2 = settling_time(tr, math.radians(30.0), 1.0, math.radians(0.6))
        ov = math.degrees(np.max(tr.data[:, ROLL_RAD])) - 30.0
        lines.append(f"| 30 deg bank step: settle to +-2 % (+-5 %), overshoot | {v:.1f} | <= 3 s | "
                     f"{ts2:.2f} s ({ts:.2f} s), {ov:.2f} deg | {'yes' if ts2 <= 3.0 else 'NO'} |")
        bar.update()
        for c in ACCEL_CASES:
            tr = fly_accel_command(accel_command(*c), 2.5, airspeed_mps=v)
            got = np.array(achieved_components(tr, 1.75, 2.25))
            want = np.array(c)
            err = float(np.linalg.norm(got - want) / np.linalg.norm(want))
            if v == 25.0:
                accel_traces[c] = tr
            lines.append(f"| accel (lat, up, along) {c} at 2 s | {v:.1f} | within 20 % | "
                         f"({got[0]:.2f}, {got[1]:.2f}, {got[2]:.2f}) m/s^2, {100 * err:.1f} % | "
                         f"{'yes' if err < 0.2 else 'NO'} |")
            bar.update()
    for c in ((0.0, 1.0, 0.0), (2.0, 0.0, 0.0)):
        # baseline: the memoryless conversion (pitch built on the measured flight path)
        trb = fly_accel_command(accel_command(*c), 3.0, use_tracker=False)
        trt = fly_accel_command(accel_command(*c), 3.0)
        want = np.array(c)
        eb = [float(np.linalg.norm(np.array(achieved_components(trb, t - 0.25, t + 0.25)) - want)) / np.linalg.norm(want)
              for t in (2.0, 2.75)]
        et = [float(np.linalg.norm(np.array(achieved_components(trt, t - 0.25, t + 0.25)) - want)) / np.linalg.norm(want)
              for t in (2.0, 2.75)]
        lines.append(f"| baseline memoryless setpoint vs tracker, accel {c}: error at 2 s / 2.75 s | 25.0 | "
                     f"(comparison) | {100 * eb[0]:.1f} / {100 * eb[1]:.1f} % vs {100 * et[0]:.1f} / {100 * et[1]:.1f} % | - |")
    lvl = fly_accel_command(altitude_hold_command(), 60.0, label="level")
    dev = float(np.max(np.abs(lvl.data[:, ALT_M] - lvl.data[0, ALT_M])))
    vdev = float(np.max(np.abs(lvl.data[:, AIRSPEED_MPS] - 25.0)))
    lines.append(f"| level flight 60 s (setpoint + attitude loop): max altitude / airspeed error | 25.0 | "
                 f"< 5 m | {dev:.2f} m / {vdev:.2f} m/s | {'yes' if dev < 5 else 'NO'} |")
    bar.update()
    a = fly_accel_command(accel_command(2.0, 0.5, 0.0), 3.0)
    b = fly_accel_command(accel_command(2.0, 0.5, 0.0), 3.0)
    same = bool(np.array_equal(a.data, b.data))
    lines.append(f"| same inputs -> identical trajectory (3 s, bit-exact) | 25.0 | identical | "
                 f"{'identical' if same else 'DIFFERENT'} | {'yes' if same else 'NO'} |")
    bar.update()
    raw = []
    for _ in range(reps):
        raw.append(raw_step_rate(24000))
        bar.update()
    bar.close()
    # controlled loop rate (sim + attitude loop + 20 Hz setpoint) vs raw, same process
    t0 = time.perf_counter()
    fly_accel_command(accel_command(1.0, 0.0, 0.0), 20.0)
    ctl_rate = 20.0 * 120.0 / (time.perf_counter() - t0)
    raw_med = statistics.median(raw)
    print("\n".join(lines))
    print()
    print("| rate | steps/s | x real time at 120 Hz | ratio to raw |")
    print("|---|---|---|---|")
    print(f"| raw JSBSim step (median of {reps}) | {raw_med:,.0f} | {raw_med / 120:.0f} | 1.00 |")
    print(f"| JSBSim + attitude loop + setpoint (Python) | {ctl_rate:,.0f} | {ctl_rate / 120:.0f} | "
          f"{ctl_rate / raw_med:.2f} |")

    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axs = plt.subplots(2, 2, figsize=(12, 8))
    for v, tr in bank_traces.items():
        axs[0, 0].plot(tr.data[:, T_S], np.degrees(tr.data[:, ROLL_RAD]), label=f"{v:g} m/s")
    axs[0, 0].axhline(30.0, color="k", lw=0.5)
    for lim in (28.5, 31.5):
        axs[0, 0].axhline(lim, color="k", lw=0.5, ls=":")
    axs[0, 0].set(title="30 deg bank step (step at 1 s)", xlabel="t [s]", ylabel="roll [deg]")
    axs[0, 0].legend()
    axs[0, 1].plot(lvl.data[:, T_S], lvl.data[:, ALT_M] - lvl.data[0, ALT_M])
    axs[0, 1].set(title="level flight: altitude error", xlabel="t [s]", ylabel="dh [m]")
    for c, tr in accel_traces.items():
        t = tr.data[:, T_S]
        vel = tr.data[:, [VE, VN, VU]]
        acc = np.gradient(vel, t, axis=0)
        k = int(np.argmax(np.abs(c)))
        if k == 0:
            y = np.array([ai @ left_unit(vi) for ai, vi in zip(acc, vel)])
        elif k == 1:
            y = acc[:, 2]
        else:
            y = np.array([ai @ along_unit(vi) for ai, vi in zip(acc, vel)])
        kern = np.ones(15) / 15
        axs[1, 0].plot(t[7:-7], np.convolve(y, kern, mode="valid"), label=f"{c}")
        axs[1, 0].axhline(c[k], color="k", lw=0.3)
    axs[1, 0].axvline(2.0, color="k", ls=":")
    axs[1, 0].set(title="commanded acceleration, dominant component (25 m/s)", xlabel="t [s]",
                  ylabel="a [m/s^2]")
    axs[1, 0].legend(fontsize=7)
    axs[1, 1].bar(["raw JSBSim", "with loops"], [raw_med, ctl_rate])
    axs[1, 1].set(title="steps per second (120 Hz model)", ylabel="steps/s")
    fig.tight_layout()
    png = out / "bench_autopilot.png"
    fig.savefig(png, dpi=110)
    print(f"\nwrote {png}")
    return 0


