#!/usr/bin/env python3
"""Weather / navigation-error benchmark (issue 15): following error per condition and follower with
95 % CIs, obstacle fix error versus navigation noise against the CRLB; ``--docs`` regenerates
docs/bench/weather.md and its plot. Logic: sitl/mission/bench_weather.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.mission.bench_weather import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
