#!/usr/bin/env python3
"""Fault-injection benchmark of the multi-process mission (issue 8): nominal, 30 % Zenoh + 20 % MAVLink
loss, a 10 s MUAV partition, a 2 s MAVLink blackout; prints the table, writes out/bench_faults/.
Logic: sitl/mission/bench_faults.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.mission.bench_faults import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
