"""The small-array path of companion.mesh.bounds.real (issue 13: validation cost under a flood) checks
exactly what the numpy path checks, in the same order, with the same messages."""

from __future__ import annotations

import numpy as np
import pytest

from companion.mesh import bounds
from companion.mesh.bounds import SMALL_REAL_SIZE, CodecError, real

CASES = [1.5, -2.0, 0.0, [1.0, 2.0, 3.0], [0.0, -1.0], [], float("nan"), [1.0, float("inf")], 1e12, [-1e12, 0.0],
         [3.0, 0.0], [1e-9, 2.0], [-0.0], np.arange(16.0) - 4.0, [True, 2], np.float32(7.5)]


def _numpy_path(monkeypatch, *args, **kw):
    monkeypatch.setattr(bounds, "SMALL_REAL_SIZE", -1)          # every size through the numpy reductions
    try:
        return real(*args, **kw)
    finally:
        monkeypatch.setattr(bounds, "SMALL_REAL_SIZE", SMALL_REAL_SIZE)


def _outcome(fn):
    try:
        return ("ok", np.asarray(fn()).tolist())
    except CodecError as exc:
        return ("err", str(exc))


@pytest.mark.parametrize("values", CASES)
@pytest.mark.parametrize("flags", [{}, {"positive": True}, {"nonneg": True}, {"bound": 10.0}])
def test_small_path_equals_numpy_path(values, flags, monkeypatch):
    fast = _outcome(lambda: real("x", values, **flags))
    slow = _outcome(lambda: _numpy_path(monkeypatch, "x", values, **flags))
    assert fast == slow


def test_shape_is_checked_before_either_path():
    with pytest.raises(CodecError, match="shape"):
        real("x", [1.0, 2.0], shape=(3,))
    assert real("x", 2.0, shape=()).shape == ()
