"""numba's ``njit``, applied on a kernel's first call (pure bookkeeping; numba imported then).

Importing numba costs about 0.6 wall-s per process (measured under load 10 on this project's
2-core machine), and every mission process that imports the detector or the fusion (companions,
MUAV, world: 7 of a 5-UAV mission's 12) paid it at start-up, although only label-free and
absolute-model missions ever run a compiled kernel. ``@njit_lazy(cache=True)`` marks a kernel
instead; the first call of any kernel of a module imports numba and compiles every marked kernel of
that module (in definition order), rebinding the module's globals to the compiled dispatchers, so
that kernels calling kernels see compiled callees (numba resolves globals when it compiles a
caller); a kernel imported from another module is compiled with its own module and rebound too. Callers elsewhere keep the marker object, which forwards to the dispatcher: same
arguments, same results, one Python call more per kernel call.
"""

from __future__ import annotations

import functools
import threading

__all__ = ["njit_lazy"]

#: module name -> its marked kernels, in definition order (static: filled at import, like numba's own)
_KERNELS: dict[str, list["LazyKernel"]] = {}
_LOCK = threading.Lock()


class LazyKernel:
    """A marked kernel: ``py_func`` and its njit ``options``; compiled on first call."""

    def __init__(self, py_func, options: dict) -> None:
        self.py_func = py_func
        self.options = dict(options)
        self.dispatcher = None
        functools.update_wrapper(self, py_func)
        _KERNELS.setdefault(py_func.__module__, []).append(self)

    def __call__(self, *args, **kwargs):
        d = self.dispatcher
        if d is None:
            d = self.compile()
        return d(*args, **kwargs)

    def compile(self):
        """Wrap every marked kernel of this module with ``numba.njit`` (once) and return ours."""
        from numba import njit     # third party, on first use only

        with _LOCK:
            self._compile_module(njit)
        return self.dispatcher

    def _compile_module(self, njit) -> None:
        module_globals = self.py_func.__globals__
        # kernels imported from another module (``from companion.linalg_jit import solve_inplace``):
        # compiled with their own module first, then rebound here under the imported name
        for name, value in list(module_globals.items()):
            if isinstance(value, LazyKernel) and value.py_func.__module__ != self.py_func.__module__:
                if value.dispatcher is None:
                    value._compile_module(njit)
                module_globals[name] = value.dispatcher
        for k in _KERNELS[self.py_func.__module__]:
            if k.dispatcher is None:
                k.dispatcher = njit(**k.options)(k.py_func)
                module_globals[k.py_func.__name__] = k.dispatcher


def njit_lazy(**options):
    """Decorator: ``numba.njit(**options)`` applied on first call (see the module docstring)."""

    def mark(py_func):
        return LazyKernel(py_func, options)

    return mark
