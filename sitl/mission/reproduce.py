"""``skyweave reproduce``: moved to the package :mod:`sitl.reproduce` (this module keeps the old
entry point ``sitl.mission.reproduce:main``)."""

from __future__ import annotations

from sitl.reproduce.cli import DEFAULT_OUT, main  # noqa: F401 (API)

if __name__ == "__main__":
    raise SystemExit(main())
