"""Compile (or load from numba's cache) the companion's compiled kernels once, before a mission's
processes need them (issue 14 speed: :mod:`companion.isac.refine_jit`, :mod:`companion.fusion.gn_jit`).

Why: on a machine whose numba cache is cold, the first call compiles (13 s under the heavy lock,
40-60 s at load 7-10 on the 2-CPU dev machine); in a lockstep mission that first call sits inside
one cycle, longer than the launcher's DONE wait (``LAUNCHER_DONE_WAIT_S``, 20 s), and five
companions would compile the same code at once. The launcher runs ``python -m companion.jit_warm``
once before it starts a mission that uses them (label-free sensing or the absolute fusion model);
with a warm cache this is a fraction of a second. Inputs are tiny and fixed; nothing is returned
but the time it took.
"""

from __future__ import annotations

import logging
import sys
import time

import numpy as np

from companion.fusion.gn_jit import gauss_newton_absolute
from companion.isac.refine_jit import RIDGE_REL, refine_sensor

log = logging.getLogger("skyweave.jit_warm")


def warm_up() -> float:
    """Run each compiled kernel once with the argument types the pipeline uses; returns wall seconds."""
    t0 = time.monotonic()
    a_c = np.linspace(-1.0, 1.0, 8)
    b_c = np.linspace(-1.0, 1.0, 4)
    z = np.ones((4, 8))
    refine_sensor(z, z, a_c, b_c, np.array([0.1, 0.7]), np.array([0.0, 0.3]), 2, 1e-6, 1e-6, 0.1, 0.1, RIDGE_REL)
    U = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 10.0, 1.0]])
    x = np.array([100.0, 50.0, 20.0, 1.0, 0.0, 0.0])
    gauss_newton_absolute(x, U, np.zeros((4, 3)), np.full(8, 100.0), np.ones(8), 2, U[0].copy(), 0.1, 1e-10, -1.0)
    return time.monotonic() - t0


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    log.info("compiled kernels ready in %.2f s", warm_up())
    return 0


if __name__ == "__main__":
    sys.exit(main())
