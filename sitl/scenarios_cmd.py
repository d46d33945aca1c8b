"""``skyweave scenarios``: the shipped scenarios (``companion/scenarios/*.toml``), one per line,
``name  description`` (the scenario file's one-line ``description`` field)."""

from __future__ import annotations

import sys

from companion.scenario import shipped_scenarios
from companion.usage import UsageError


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv:
        raise UsageError(argv[0], "unrecognized argument (`skyweave scenarios` takes none)")
    rows = shipped_scenarios()
    width = max((len(n) for n, _ in rows), default=4)
    sys.stdout.write("".join(f"{n:{width}s}  {d or '(no description)'}\n" for n, d in rows))
    return 0
