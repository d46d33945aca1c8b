"""Small dense linear algebra for the fusion's per-cycle path, straight to LAPACK.

``numpy.linalg.solve`` / ``inv`` / ``cholesky`` / ``eigvalsh`` spend most of their time on 6x6 to
10x10 problems in Python-level type and shape checks (10-40 us per call on this machine, measured);
the LAPACK wrappers of ``scipy.linalg.lapack`` run the same routines (``gesv``, ``potrf``, ``syevd``)
in a fraction of that and give the same numbers. Same semantics as numpy: ``LinAlgError`` for a
singular or non-positive-definite matrix; NaN inputs give NaN outputs. Real float64 only, no checks.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack as _lp

_EYE = {k: np.eye(k) for k in range(1, 65)}


def solve(a, b) -> np.ndarray:
    """``a^-1 b`` (``[n, n]``, ``[n]`` or ``[n, k]``) by LU (``dgesv``, as ``numpy.linalg.solve``)."""
    _, _, x, info = _lp.dgesv(a, b)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return x


def inv(a) -> np.ndarray:
    """``a^-1`` (``dgesv`` against the identity, as ``numpy.linalg.inv``)."""
    n = a.shape[0]
    return solve(a, _EYE[n] if n in _EYE else np.eye(n))


def cholesky(a) -> np.ndarray:
    """Lower Cholesky factor ``L`` (``dpotrf``, upper triangle zeroed, as ``numpy.linalg.cholesky``)."""
    c, info = _lp.dpotrf(a, lower=1, clean=1)
    if info > 0:
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    return c


def eigvalsh(a) -> np.ndarray:
    """Ascending eigenvalues of a symmetric matrix (lower triangle; ``dsyevd``, as ``numpy.linalg.eigvalsh``)."""
    w, _, info = _lp.dsyevd(a, compute_v=0, lower=1)
    if info > 0:
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return w
