#!/usr/bin/env python3
"""Fusion benchmark: TWLS vs the formation CRLB, VFEO paper vs fast, latency (issue 3).

Thin shell around :func:`sitl.bench_fusion_docs.main` (:func:`companion.fusion.bench.main` plus ``--docs``); same as ``skyweave bench-fusion``.
Run ``.venv/bin/python scripts/bench_fusion.py --help``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.bench_fusion_docs import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
