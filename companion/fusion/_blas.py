"""One-thread BLAS for the fusion's small matrices (``[2P-2, 6]`` products, 8x8 solves).

Multi-threaded OpenBLAS on such sizes only adds thread hand-offs; on shared cores it made
VFEO ``fast`` 2-40x slower (P = 5: 24 -> 10 ms, P = 20: 1 s -> 26 ms, measured). Same
approach as ``companion.isac.estimators`` (threadpoolctl, pinned in pyproject.toml).
"""

from __future__ import annotations

from functools import lru_cache


@lru_cache(maxsize=1)
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def single_thread_blas():
    """Context manager: BLAS limited to one thread inside, restored on exit."""
    return _controller().limit(limits=1, user_api="blas")
