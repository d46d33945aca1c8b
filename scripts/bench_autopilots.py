#!/usr/bin/env python3
"""Issue 12 comparisons on the default mission: 6 UAVs with their own EKF origins (500 m apart) vs one
common origin, and the PX4-dialect SITL vs the ArduPlane one; prints the table, writes out/bench_autopilots/.
Logic: sitl/mission/bench_autopilots.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.mission.bench_autopilots import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
