#!/usr/bin/env python3
"""Detection benchmark: Pd against SNR, achieved Pfa, batched latency (issue 14).

Thin shell around :func:`sitl.detection_bench.main`. Writes a table, ``pd_vs_snr.png``
and ``results.json`` into ``--out`` (default out/bench_detection).
Run ``.venv/bin/python scripts/bench_detection.py --help``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.detection_bench import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
