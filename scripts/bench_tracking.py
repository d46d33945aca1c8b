#!/usr/bin/env python3
"""Label-free tracking benchmark: GOSPA, purity, false / missed tracks, friend leakage, Pd vs SNR,
detection and association latency for P = 5, 10, 20 with 1 to 5 obstacles (issue 14).

Thin shell around :func:`sitl.tracking_bench.main`. Writes a table, ``gospa_over_time.png``,
``tracks_over_time.png`` and ``results.json`` into ``--out`` (default out/bench_tracking); ``--docs``
rewrites docs/bench/tracking.md. Run ``.venv/bin/python scripts/bench_tracking.py --help``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.tracking_bench import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
