#!/usr/bin/env python3
"""Sensing benchmark: DM-RS ISAC range/range-rate estimators vs the CRLB (issue 2).

Thin shell around :func:`sitl.bench_sensing.main`; same as ``skyweave bench-sensing``.
Run ``.venv/bin/python scripts/bench_sensing.py --help``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.bench_sensing import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
