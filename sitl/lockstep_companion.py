"""``python -m sitl.lockstep_companion --lockstep-port P [--lockstep-host H] <companion args>``.

The companion process (:mod:`companion.companion_proc`) with the simulation's lockstep clock of its
SITL autopilot plugged in (:class:`sitl.clock.LockstepCoordinator`, GRANT/DONE over UDP). What flies
on an aircraft never imports ``sitl``: the lockstep hook reaches the companion through
:class:`companion.link.StepClock`, supplied here.
"""

from __future__ import annotations

import sys
from pathlib import Path

from companion import companion_proc
from companion.signing import load_key
from companion.usage import UsageError, UsageParser, bounded_int, report_usage_error
from companion.lifecycle import hard_exit
from sitl.clock import LockstepCoordinator


def main(argv: list[str] | None = None) -> int:
    ap = UsageParser(prog="skyweave-lockstep-companion", add_help=False)
    ap.add_argument("--lockstep-port", type=bounded_int(1, 65535), required=True,
                    help="the SITL autopilot's lockstep port")
    ap.add_argument("--lockstep-host", default="127.0.0.1")
    ap.add_argument("--lockstep-key", type=Path, default=None,
                    help="authenticate GRANT/DONE with this run key (sitl/clock.py, version 2)")
    try:
        ns, rest = ap.parse_known_args(sys.argv[1:] if argv is None else argv)
    except UsageError as exc:
        return report_usage_error(exc)
    addr = (ns.lockstep_host, ns.lockstep_port)
    key = load_key(ns.lockstep_key) if ns.lockstep_key is not None else None
    return companion_proc.main(rest, step_clock_factory=lambda timeout_s: LockstepCoordinator(
        [addr], timeout_s=timeout_s, key=key))


if __name__ == "__main__":
    hard_exit(main())
