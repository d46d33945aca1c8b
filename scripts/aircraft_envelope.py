#!/usr/bin/env python3
"""Measure the flight envelope of the Skyweave JSBSim UAV and write envelope.json.

Usage::

    .venv/bin/python scripts/aircraft_envelope.py            # measure from JSBSim, print, write
    .venv/bin/python scripts/aircraft_envelope.py --analytic # closed-form figures from the parameters
    .venv/bin/python scripts/aircraft_envelope.py --no-write # print only

The logic lives in :mod:`sitl.envelope_measure`; this script is a thin shell.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.envelope import envelope_path, save_envelope  # noqa: E402
from sitl import envelope_measure  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--aircraft", default="skyweave_uav", help="aircraft folder name under aircraft/")
    ap.add_argument("--analytic", action="store_true",
                    help="compute from the published parameters instead of flying the JSBSim model")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    ap.add_argument("--out", default=None, help="output JSON path (default aircraft/<name>/envelope.json)")
    args = ap.parse_args(argv)
    if args.analytic:
        env, extra = envelope_measure.analytic_envelope(args.aircraft)
    else:
        env, extra = envelope_measure.measure_envelope(args.aircraft, progress=True)
    print(envelope_measure.format_table(env, extra))
    if not args.no_write:
        out = Path(args.out) if args.out else envelope_path(args.aircraft)
        save_envelope(env, out, extra)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
