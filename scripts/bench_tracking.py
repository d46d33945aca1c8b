#!/usr/bin/env python3
"""Label-free tracking benchmark: GOSPA, purity, false / missed tracks, friend leakage, Pd vs SNR,
detection and association latency for P = 5, 10, 20 with 1 to 5 obstacles (issue 14).

Thin shell around :func:`sitl.tracking_bench.main`. Writes a table, ``gospa_over_time.png``,
``tracks_over_time.png`` and ``results.json`` into ``--out`` (default out/bench_tracking); ``--docs``
rewrites docs/bench/tracking.md. ``--mission jsbsim``: the default JSBSim mission label-free vs
labelled (:mod:`sitl.labelfree_jsbsim_bench`, docs/bench/tracking_jsbsim.md). Run ``.venv/bin/python scripts/bench_tracking.py --help``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

def _main(argv: list[str]) -> int:
    """``--mission jsbsim``: the default JSBSim mission, label-free vs labelled
    (:mod:`sitl.labelfree_jsbsim_bench`); otherwise the scan-level bench (:mod:`sitl.tracking_bench`)."""
    if "--mission" in argv:
        i = argv.index("--mission")
        if argv[i + 1:i + 2] != ["jsbsim"]:
            print("error: --mission: only 'jsbsim' is known", file=sys.stderr)
            return 2
        from sitl.labelfree_jsbsim_bench import main as mission_main

        return mission_main(argv[:i] + argv[i + 2:])
    from sitl.tracking_bench import main

    return main(argv)


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
