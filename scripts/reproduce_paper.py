#!/usr/bin/env python3
"""Reproduce the paper's Section VI (thin wrapper around sitl.mission.reproduce; see --help)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sitl.reproduce.cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
