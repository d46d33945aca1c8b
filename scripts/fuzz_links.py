#!/usr/bin/env python
"""Fuzz the live processes' inputs: malformed MAVLink into `skyweave sitl` (UDP) and malformed Zenoh
payloads into a flying mission's MUAV, world, companions and launcher; prints the table target,
frames sent, counted as dropped/invalid, accepted, crashes (see sitl/mission/fuzz.py).

    .venv/bin/python scripts/fuzz_links.py                       # 100 000 + 100 000
    .venv/bin/python scripts/fuzz_links.py --mavlink 5000 --zenoh 5000 --duration 60
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sitl.mission.fuzz import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
