"""The ``skyweave`` console command.

Subcommands are registered in :data:`COMMANDS` as ``name -> "module:function"``;
each function takes the remaining argv list and returns an exit code, so that
importing one subcommand never imports the heavy dependencies of another.

``skyweave --version`` prints the version; ``skyweave scenarios`` lists the shipped
scenarios with their one-line ``description``. A usage error of any subcommand (bad
flag, bad scenario, a refused pre-flight check) is one line on stderr,
``error: <field>: <problem>``, and exit status 2 (:mod:`companion.usage`).
"""

from __future__ import annotations

import importlib
import sys

from companion import __version__
from companion.usage import UsageError, report_usage_error

#: name -> ("module:function", one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "bench-sensing": ("sitl.bench_sensing:main", "Monte Carlo of the ISAC range/Doppler estimators vs the CRLB"),
    "bench-fusion": ("sitl.bench_fusion_docs:main", "TWLS fusion vs the formation CRLB, VFEO paper vs fast, latency"),
    "campaign": ("sitl.campaign.cli:main", "campaign SPEC.toml: sweeps of lockstep missions (local pool or Ray), Parquet + plots"),
    "reproduce": ("sitl.reproduce.cli:main", "reproduce the paper's Section VI: missions, figures, table"),
    "mission": ("sitl.mission.launcher:main", "mission run [SCENARIO] | mission merge RUN: the multi-process SITL mission over Zenoh"),
    "scenarios": ("sitl.scenarios_cmd:main", "list the shipped scenarios (companion/scenarios/*.toml) with descriptions"),
    "sitl": ("sitl.autopilot:main", "one SITL UAV: JSBSim behind an ArduPlane-like MAVLink autopilot (UDP)"),
    "envelope": ("sitl.envelope_measure:main", "measure the UAV flight envelope from the JSBSim model, write envelope.json"),
    "keygen": ("companion.signing:main", "keygen --uavs N --out DIR: one MAVLink 2 signing key file per UAV"),
    "bench-weather": ("sitl.mission.bench_weather:main", "following error in wind / GPS noise per follower, fix error vs navigation noise"),
    "bench-autopilot": ("sitl.physics_bench:main", "JSBSim step responses under the control laws (no MAVLink), raw step rate"),
}

DESCRIPTION = "Skyweave: SITL and companion stack for ISAC-sensing fixed-wing UAV formations."


def _help() -> str:
    lines = ["usage: skyweave [--version] COMMAND [ARGS...]", "", DESCRIPTION, "", "commands:"]
    lines += [f"  {name:18s} {text}" for name, (_, text) in sorted(COMMANDS.items())]
    lines += ["", "`skyweave COMMAND --help` for a command's options. Exit status 2: usage error."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        sys.stdout.write(_help())
        return 0
    if argv[0] == "--version":
        sys.stdout.write(f"skyweave {__version__}\n")
        return 0
    try:
        if argv[0] not in COMMANDS:
            raise UsageError("command", f"unknown command {argv[0]!r}; one of: {', '.join(sorted(COMMANDS))}")
        mod_name, func_name = COMMANDS[argv[0]][0].split(":")
        func = getattr(importlib.import_module(mod_name), func_name)
        return int(func(argv[1:]) or 0)
    except UsageError as exc:
        return report_usage_error(exc)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
