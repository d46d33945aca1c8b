#!/usr/bin/env python3
"""Real-time factor (issue 15): interleaved pairs of fixedwing_wind and the calm fixedwing mission;
prints the table, --docs writes docs/bench/rtf_wind.md. Logic: sitl/mission/bench_rtf_wind.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.mission.bench_rtf_wind import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
