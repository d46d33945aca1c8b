"""The ``skyweave`` console command.

Subcommands are registered in :data:`COMMANDS` as ``name -> "module:function"``;
each function takes the remaining argv list and returns an exit code, so that
importing one subcommand never imports the heavy dependencies of another.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: name -> ("module:function", one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "bench-sensing": ("sitl.bench_sensing:main", "Monte Carlo of the ISAC range/Doppler estimators vs the CRLB"),
    "bench-fusion": ("sitl.bench_fusion_docs:main", "TWLS fusion vs the formation CRLB, VFEO paper vs fast, latency"),
    "reproduce": ("sitl.mission.reproduce:main", "reproduce the paper's Section VI: missions, figures, table"),
    "mission": ("sitl.mission.launcher:main", "mission run [SCENARIO] | mission merge RUN: the multi-process SITL mission over Zenoh"),
    "sitl": ("sitl.autopilot:main", "one SITL UAV: JSBSim behind an ArduPlane-like MAVLink autopilot (UDP)"),
    "envelope": ("sitl.envelope_measure:main", "measure the UAV flight envelope from the JSBSim model, write envelope.json"),
    "keygen": ("companion.signing:main", "keygen --uavs N --out DIR: one MAVLink 2 signing key file per UAV"),
    "bench-autopilot": ("sitl.physics_bench:main", "JSBSim step responses under the control laws (no MAVLink), raw step rate"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="skyweave",
        description="Skyweave: SITL and companion stack for ISAC-sensing fixed-wing UAV formations.",
    )
    parser.add_argument("command", nargs="?", choices=sorted(COMMANDS), help="subcommand")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments of the subcommand")
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        print("\nsubcommands:")
        for name, (_, text) in sorted(COMMANDS.items()):
            print(f"  {name:18s} {text}")
        return 0
    ns = parser.parse_args(argv[:1])
    target, _ = COMMANDS[ns.command]
    mod_name, func_name = target.split(":")
    func = getattr(importlib.import_module(mod_name), func_name)
    return int(func(argv[1:]) or 0)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
