#!/usr/bin/env python
"""Real-time factor of the multi-process mission for 1, 5, 10, 20 UAVs (see sitl/mission/bench.py)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sitl.mission.bench import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
