"""Errors a user can read: one line ``error: <field>: <problem>``, exit status 2, no traceback.

Every entry point (``skyweave`` and its subcommands, ``python -m companion.companion_proc``,
``companion.muav``, ``sitl.world``, ``sitl.autopilot``) parses its arguments with
:class:`UsageParser` and runs its body through :func:`guarded`:

* a bad flag value, an unknown flag or a missing argument (argparse) -> :class:`UsageError`;
* a scenario that does not load or validate (:mod:`companion.scenario`) -> :class:`UsageError`
  whose ``field`` is the scenario field (``uav[1].id``) or the flag (``--duration``);
* :func:`guarded` logs ``error: <field>: <problem>`` on stderr and returns :data:`EXIT_USAGE`.

Anything else (a bug) keeps its traceback: only usage errors are turned into one line.
:func:`setup_logging` configures the one ``logging`` handler of a process (``--log-level``).
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
from typing import Callable, NoReturn

#: Exit status of a usage error (bad flag, bad scenario, refused before any process starts).
EXIT_USAGE: int = 2

LOG_LEVELS = ("debug", "info", "warning", "error")
_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"

log = logging.getLogger("skyweave")


class UsageError(ValueError):
    """A problem the user can fix in the command line or the scenario: ``str()`` is
    ``"<field>: <problem>"`` (one line). A ``ValueError``, so existing callers still catch it."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = str(field)
        self.problem = " ".join(str(problem).split())      # one line
        super().__init__(f"{self.field}: {self.problem}")

    @classmethod
    def from_value_error(cls, exc: BaseException, default_field: str = "scenario") -> "UsageError":
        """Wrap a ``ValueError`` whose message is ``"<field>: <problem>"`` (the scenario convention);
        without a field prefix the field is ``default_field``."""
        if isinstance(exc, UsageError):
            return exc
        text = " ".join(str(exc).split())
        m = re.match(r"^([A-Za-z_\-][\w.\[\]\-]*): (.+)$", text)
        if m:
            return cls(m.group(1), m.group(2))
        m = re.match(r"^([A-Za-z_][\w\-]*(?:\.[\w\-]+|\[\d+\])+) (.+)$", text)    # "a.b[1] must be ..."
        if m:
            return cls(m.group(1), m.group(2))
        return cls(default_field, text)


class UsageParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that raises :class:`UsageError` instead of printing the usage
    and exiting (``-h`` still prints the help and exits 0)."""

    def error(self, message: str) -> NoReturn:
        m = re.match(r"^argument ([^:]+): (.+)$", message)
        if m:
            raise UsageError(m.group(1).split("/")[-1], m.group(2))
        m = re.match(r"^the following arguments are required: (.+)$", message)
        if m:
            raise UsageError(m.group(1), "required")
        m = re.match(r"^unrecognized arguments: (.+)$", message)
        if m:
            raise UsageError(m.group(1).split()[0], "unrecognized argument")
        raise UsageError(self.prog, message)


def add_log_level_arg(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    ap.add_argument("--log-level", choices=LOG_LEVELS, default="info", help="logging level (default %(default)s)")
    return ap


def setup_logging(level: str = "info") -> None:
    """The process's one logging handler (stderr, timestamped), at ``level``; idempotent."""
    root = logging.getLogger()
    if not any(getattr(h, "_skyweave", False) for h in root.handlers):
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter(_LOG_FORMAT))
        h._skyweave = True  # type: ignore[attr-defined]
        root.addHandler(h)
    root.setLevel(getattr(logging, str(level).upper(), logging.INFO))


def report_usage_error(exc: UsageError) -> int:
    """Write ``error: <field>: <problem>`` (one line) on stderr; return :data:`EXIT_USAGE`."""
    sys.stderr.write(f"error: {exc}\n")      # the user-facing line itself, not a log record
    sys.stderr.flush()
    return EXIT_USAGE


def guarded(body: Callable[[], int | None]) -> int:
    """Run an entry point's body; a :class:`UsageError` becomes one line on stderr and exit 2."""
    try:
        return int(body() or 0)
    except UsageError as exc:
        return report_usage_error(exc)


def bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[lo, hi]`` (else argparse's ``argument X: ...`` -> UsageError)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v

    parse.__name__ = "int"
    return parse
