#!/usr/bin/env python3
"""Step responses of the JSBSim UAV under the Skyweave control laws (no MAVLink).

    .venv/bin/python scripts/bench_autopilot.py [--out out/bench_autopilot] [--quick]

Thin shell around :func:`sitl.physics_bench.main` (also ``skyweave bench-autopilot``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sitl.physics_bench import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
