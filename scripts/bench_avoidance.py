#!/usr/bin/env python3
"""Avoidance margin benchmark (issue 15 item 5): minimum obstacle distance against r_s over seeds,
for the envelope-aware, instant and paper avoidance laws; prints the table..
Logic: sitl/mission/bench_avoidance.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.mission.bench_avoidance import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
