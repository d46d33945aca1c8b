"""companion.lazy_jit: numba is imported only when a kernel first runs, and the compiled kernels
compute what the plain Python functions compute."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from companion import lazy_jit, linalg_jit  # noqa: F401  (linalg_jit registers solve_inplace)
from companion.fusion import gn_jit  # noqa: F401  (registers its kernels)


def test_mission_processes_do_not_import_numba_at_start():
    code = ("import sys; import companion.companion_proc, companion.muav, sitl.world, sitl.lockstep_companion; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"


def test_compiled_kernel_equals_python_and_rebinds_the_module():
    kernels = {k.py_func.__name__: k for k in lazy_jit._KERNELS["companion.fusion.gn_jit"]}
    assert set(kernels) >= {"_residual", "_jacobian", "gauss_newton_absolute"}
    solve = lazy_jit._KERNELS["companion.linalg_jit"][0]        # the marker (the module global may be compiled)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6)) + 6 * np.eye(6)
    b = rng.normal(size=6)
    b_py, b_jit = b.copy(), b.copy()
    assert solve.py_func(a.copy(), b_py) and solve(a.copy(), b_jit)        # the marker compiles on call
    np.testing.assert_allclose(b_jit, np.linalg.solve(a, b), rtol=1e-10)
    np.testing.assert_allclose(b_jit, b_py, rtol=1e-12)
    assert not solve.py_func(np.zeros((6, 6)), b.copy())                   # singular: False, both
    assert not solve(np.zeros((6, 6)), b.copy())
    # calling a kernel of gn_jit compiles its module at once: its own kernels and the imported solve are
    # rebound to their dispatchers (numba cannot call the marker objects)
    kernels["_residual"].compile()
    for name, k in kernels.items():
        assert k.dispatcher is not None and getattr(gn_jit, name) is k.dispatcher
    assert gn_jit.solve_inplace is solve.dispatcher
