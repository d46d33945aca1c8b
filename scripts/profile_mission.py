#!/usr/bin/env python
"""Per-process CPU profile (py-spy) of one lockstep mission (see sitl/mission/profile.py)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sitl.mission.profile import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
