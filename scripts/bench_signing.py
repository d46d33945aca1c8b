#!/usr/bin/env python3
"""Signing overhead (issue 13): interleaved pairs of the default mission with signing + lockstep
authentication on vs --no-signing; prints the table, --docs writes docs/bench/signing.md.
Logic: sitl/mission/bench_signing.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.mission.bench_signing import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
