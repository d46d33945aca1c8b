#!/usr/bin/env python3
"""Autopilot step responses flown through MAVLink: a pymavlink client (lockstep) flying a live
SITL process in GUIDED with SET_ATTITUDE_TARGET.

Prints the 30 deg bank step (settling time, 5 % band), 60 s altitude hold (companion PD ->
companion/setpoint.py), and horizontal / vertical acceleration commands (achieved after 2 s),
and plots them. The in-process control-law responses are scripts/bench_autopilot.py.
Run ``.venv/bin/python scripts/bench_autopilot_mavlink.py --help``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("JSBSIM_DEBUG", "0")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hold-s", type=float, default=60.0, help="altitude-hold duration, s (default 60)")
    ap.add_argument("--lateral", type=float, default=3.0, help="horizontal acceleration command, m/s^2")
    ap.add_argument("--vertical", type=float, default=1.0, help="vertical acceleration command, m/s^2")
    ap.add_argument("--out", type=Path, default=Path("out/bench_autopilot_mavlink"), help="output folder")
    args = ap.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from sitl import mavlink_bench as B

    with tqdm(total=4, desc="MAVLink step responses") as bar:
        bank = B.bank_step(30.0)
        bar.update(1)
        hold = B.altitude_hold(args.hold_s)
        bar.update(1)
        hor = B.accel_response("horizontal", args.lateral)
        bar.update(1)
        ver = B.accel_response("vertical", args.vertical)
        bar.update(1)

    print("\n| response (GUIDED, SET_ATTITUDE_TARGET over MAVLink, lockstep) | measured | requirement | met |")
    print("|---|---|---|---|")
    print(f"| 30 deg bank step: settling time (5 % band) | {bank['settle_s']:.2f} s "
          f"(90 % rise {bank['rise_90_s']:.2f} s, overshoot {bank['overshoot_deg']:+.2f} deg) | <= 3 s | "
          f"{'yes' if bank['settle_s'] <= 3.0 else 'NO'} |")
    print(f"| level flight {args.hold_s:.0f} s: max altitude deviation | {hold['max_abs_dev_m']:.2f} m | < 5 m | "
          f"{'yes' if hold['max_abs_dev_m'] < 5.0 else 'NO'} |")
    for name, r in (("horizontal", hor), ("vertical", ver)):
        cross = "vertical" if name == "horizontal" else "lateral"
        print(f"| {name} acceleration {r['commanded']:.1f} m/s^2: achieved after 2 s | {r['at_2s']:.2f} m/s^2 "
              f"({r['error_pct_at_2s']:.1f} % off; {cross} {r['cross_at_2s']:+.2f} m/s^2) | within 20 % | "
              f"{'yes' if r['error_pct_at_2s'] <= 20.0 else 'NO'} |")

    args.out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
    a = ax[0, 0]
    a.plot(bank["t"], bank["roll_deg"])
    a.axhline(30, color="k", lw=0.5)
    a.axhspan(28.5, 31.5, color="tab:green", alpha=0.15, label="5 % band")
    a.axvline(3.0, color="tab:red", ls="--", label="3 s")
    a.set(xlabel="t since step, s", ylabel="roll, deg", title="30 deg bank step")
    a.legend()
    a = ax[0, 1]
    a.plot(hold["t"], hold["alt_dev_m"])
    a.axhspan(-5, 5, color="tab:green", alpha=0.1)
    a.set(xlabel="t, s", ylabel="altitude error, m", title=f"level flight {args.hold_s:.0f} s")
    for a, r, name in ((ax[1, 0], hor, "horizontal"), (ax[1, 1], ver, "vertical")):
        a.plot(r["t"], r["achieved"], label="achieved")
        a.plot(r["t"], r["cross_axis"], label="cross axis")
        a.axhline(r["commanded"], color="k", lw=0.5, label="commanded")
        a.axhspan(0.8 * r["commanded"], 1.2 * r["commanded"], color="tab:green", alpha=0.1)
        a.axvline(2.0, color="tab:red", ls="--")
        a.set(xlabel="t since command, s", ylabel="m/s^2", title=f"{name} acceleration")
        a.legend(fontsize=8)
    fig.tight_layout()
    path = args.out / "step_responses.png"
    fig.savefig(path, dpi=110)
    print(f"plot: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
