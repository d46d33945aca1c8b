#!/usr/bin/env python3
"""Measure the flight envelope of the Skyweave JSBSim UAV and write envelope.json.

Usage::

    .venv/bin/python scripts/aircraft_envelope.py            # measure from JSBSim, print, write
    .venv/bin/python scripts/aircraft_envelope.py --analytic # closed-form figures from the parameters
    .venv/bin/python scripts/aircraft_envelope.py --no-write # print only

Thin shell around :func:`sitl.envelope_measure.main` (also ``skyweave envelope``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sitl.envelope_measure import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
