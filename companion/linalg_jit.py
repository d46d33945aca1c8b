"""Small dense solves for the compiled kernels (pure; numba through :mod:`companion.lazy_jit`).

One function, compiled per argument type: the detector's complex gain solve
(``companion/isac/refine_jit.py``, ``K <= 24``) and the absolute model's real 6x6 normal
equations (``companion/fusion/gn_jit.py``). Sizes this small are faster as plain loops than as a
LAPACK call from compiled code, and compile in a fraction of the time.
"""

from __future__ import annotations

import math

from companion.lazy_jit import njit_lazy

__all__ = ["solve_inplace"]


@njit_lazy(cache=True)
def solve_inplace(a, b) -> bool:
    """``b <- a^-1 b`` in place, ``a`` ``[n, n]`` and ``b`` ``[n]`` (real or complex) both overwritten,
    by Gaussian elimination with partial pivoting (LAPACK ``gesv``'s method, unblocked). ``False``,
    with ``b`` partly reduced, when a pivot is zero or not finite (singular); ``True`` otherwise."""
    n = b.size
    for c in range(n):
        piv = c
        best = abs(a[c, c])
        for i in range(c + 1, n):
            if abs(a[i, c]) > best:
                best = abs(a[i, c])
                piv = i
        if best == 0.0 or not math.isfinite(best):
            return False
        if piv != c:
            for j in range(n):
                t = a[c, j]
                a[c, j] = a[piv, j]
                a[piv, j] = t
            t = b[c]
            b[c] = b[piv]
            b[piv] = t
        for i in range(c + 1, n):
            f = a[i, c] / a[c, c]
            for j in range(c + 1, n):
                a[i, j] -= f * a[c, j]
            b[i] -= f * b[c]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= a[i, j] * b[j]
        b[i] = acc / a[i, i]
    return True
