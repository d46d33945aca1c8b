#!/usr/bin/env python3
"""Step responses of the JSBSim UAV under the Skyweave control laws (no MAVLink).

Prints a table of the issue-4 figures measured directly on the physics and the
loops (30 deg bank step settling, 60 s level-flight altitude hold, commanded
accelerations achieved after 2 s, determinism) and the raw JSBSim step rate,
and writes a PNG plot. The MAVLink path (SITL process + pymavlink client) can
at best reproduce these figures.

    .venv/bin/python scripts/bench_autopilot.py [--out out/bench_autopilot] [--quick]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from sitl import physics_bench as B  # noqa: E402

ACCEL_CASES = [  # (lateral left +, vertical up +, along-track +), m/s^2
    (2.0, 0.0, 0.0), (-3.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (2.0, 0.8, 0.0),
    (0.0, 0.0, 0.5), (0.0, 0.0, -0.5), (1.5, 0.5, 0.3),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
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
        tr = B.bank_step(30.0, v, t_step_s=1.0, duration_s=8.0)
        bank_traces[v] = tr
        ts = B.settling_time(tr, math.radians(30.0), 1.0, math.radians(1.5))
        ts2 = B.settling_time(tr, math.radians(30.0), 1.0, math.radians(0.6))
        ov = math.degrees(np.max(tr.data[:, B.ROLL_RAD])) - 30.0
        lines.append(f"| 30 deg bank step: settle to +-5 % (+-2 %), overshoot | {v:.1f} | <= 3 s | "
                     f"{ts:.2f} s ({ts2:.2f} s), {ov:.2f} deg | {'yes' if ts <= 3.0 else 'NO'} |")
        bar.update()
        for c in ACCEL_CASES:
            tr = B.fly_accel_command(B.accel_command(*c), 2.5, airspeed_mps=v)
            got = np.array(B.achieved_components(tr, 1.75, 2.25))
            want = np.array(c)
            err = float(np.linalg.norm(got - want) / np.linalg.norm(want))
            if v == 25.0:
                accel_traces[c] = tr
            lines.append(f"| accel (lat, up, along) {c} at 2 s | {v:.1f} | within 20 % | "
                         f"({got[0]:.2f}, {got[1]:.2f}, {got[2]:.2f}) m/s^2, {100 * err:.1f} % | "
                         f"{'yes' if err < 0.2 else 'NO'} |")
            bar.update()
    lvl = B.fly_accel_command(B.altitude_hold_command(), 60.0, label="level")
    dev = float(np.max(np.abs(lvl.data[:, B.ALT_M] - lvl.data[0, B.ALT_M])))
    vdev = float(np.max(np.abs(lvl.data[:, B.AIRSPEED_MPS] - 25.0)))
    lines.append(f"| level flight 60 s (setpoint + attitude loop): max altitude / airspeed error | 25.0 | "
                 f"< 5 m | {dev:.2f} m / {vdev:.2f} m/s | {'yes' if dev < 5 else 'NO'} |")
    bar.update()
    a = B.fly_accel_command(B.accel_command(2.0, 0.5, 0.0), 3.0)
    b = B.fly_accel_command(B.accel_command(2.0, 0.5, 0.0), 3.0)
    same = bool(np.array_equal(a.data, b.data))
    lines.append(f"| same inputs -> identical trajectory (3 s, bit-exact) | 25.0 | identical | "
                 f"{'identical' if same else 'DIFFERENT'} | {'yes' if same else 'NO'} |")
    bar.update()
    raw = []
    for _ in range(reps):
        raw.append(B.raw_step_rate(24000))
        bar.update()
    bar.close()
    # controlled loop rate (sim + attitude loop + 20 Hz setpoint) vs raw, same process
    t0 = time.perf_counter()
    B.fly_accel_command(B.accel_command(1.0, 0.0, 0.0), 20.0)
    ctl_rate = 20.0 * 120.0 / (time.perf_counter() - t0)
    raw_med = statistics.median(raw)
    print("\n".join(lines))
    print()
    print("| rate | steps/s | x real time at 120 Hz | ratio to raw |")
    print("|---|---|---|---|")
    print(f"| raw JSBSim step (median of {reps}) | {raw_med:,.0f} | {raw_med / 120:.0f} | 1.00 |")
    print(f"| JSBSim + attitude loop + setpoint (Python) | {ctl_rate:,.0f} | {ctl_rate / 120:.0f} | "
          f"{ctl_rate / raw_med:.2f} |")

    fig, axs = plt.subplots(2, 2, figsize=(12, 8))
    for v, tr in bank_traces.items():
        axs[0, 0].plot(tr.data[:, B.T_S], np.degrees(tr.data[:, B.ROLL_RAD]), label=f"{v:g} m/s")
    axs[0, 0].axhline(30.0, color="k", lw=0.5)
    for lim in (28.5, 31.5):
        axs[0, 0].axhline(lim, color="k", lw=0.5, ls=":")
    axs[0, 0].set(title="30 deg bank step (step at 1 s)", xlabel="t [s]", ylabel="roll [deg]")
    axs[0, 0].legend()
    axs[0, 1].plot(lvl.data[:, B.T_S], lvl.data[:, B.ALT_M] - lvl.data[0, B.ALT_M])
    axs[0, 1].set(title="level flight: altitude error", xlabel="t [s]", ylabel="dh [m]")
    for c, tr in accel_traces.items():
        t = tr.data[:, B.T_S]
        vel = tr.data[:, [B.VE, B.VN, B.VU]]
        acc = np.gradient(vel, t, axis=0)
        k = int(np.argmax(np.abs(c)))
        if k == 0:
            y = np.array([ai @ B.left_unit(vi) for ai, vi in zip(acc, vel)])
        elif k == 1:
            y = acc[:, 2]
        else:
            y = np.array([ai @ B.along_unit(vi) for ai, vi in zip(acc, vel)])
        kern = np.ones(15) / 15
        axs[1, 0].plot(t, np.convolve(y, kern, mode="same"), label=f"{c}")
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


if __name__ == "__main__":
    raise SystemExit(main())
