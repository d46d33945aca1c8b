"""companion.jit_warm: the compiled kernels warm once before a mission (issue 14 speed)."""

import logging
import math
import sys

from companion.jit_warm import warm_up
from sitl.mission.launcher import warm_compiled


def test_warm_up_runs_every_kernel():
    t = warm_up()
    assert math.isfinite(t) and t >= 0.0
    assert warm_up() < 30.0             # the second call only runs them (compiled in the first)


def test_launcher_warm_is_fail_safe(caplog):
    # a broken interpreter path must not stop a mission: a logged warning, no exception
    with caplog.at_level(logging.WARNING, logger="skyweave.mission"):
        warm_compiled("/nonexistent/python")
    assert any("not warmed" in r.getMessage() for r in caplog.records)


def test_launcher_warm_runs_the_module(caplog):
    # the real module in a subprocess: it exits 0, so nothing is logged as a warning
    with caplog.at_level(logging.WARNING, logger="skyweave.mission"):
        warm_compiled(sys.executable)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
