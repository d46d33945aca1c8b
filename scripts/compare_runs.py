#!/usr/bin/env python
"""Are two mission run folders' records bit-identical? (see sitl/mission/compare_runs.py)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sitl.mission.compare_runs import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
