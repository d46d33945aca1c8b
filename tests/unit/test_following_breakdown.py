"""sitl/mission/following_breakdown.py on synthetic arrays: the following phase (join, avoidance and
VFEO instants left out) and the along / cross / up split of u - VFT (ENU m, m/s)."""

import numpy as np
import pytest

from sitl.mission.following_breakdown import breakdown


def test_breakdown_splits_the_error_and_leaves_out_join_avoidance_and_vfeo():
    T, P = 40, 2
    t = np.arange(T) * 0.5
    vft = np.zeros((T, P, 3))
    vel = np.tile([0.0, 25.0, 0.0], (T, P, 1))             # flying north: along = +y, cross (left) = -x
    pos = vft + np.array([-1.0, 2.0, 0.5])                  # 2 m ahead, 1 m left, 0.5 m up: |e| = 2.291 m
    pos[:4] += [0.0, 10.0, 0.0]                             # the join: 12 m ahead until t = 2 s
    pos[20:22] += [0.0, 0.0, 30.0]                          # avoidance at 10-10.5 s (30 m up)
    pos[30] += [0.0, 0.0, 50.0]                             # a VFEO instant at 15 s
    act = np.zeros((T, P), bool)
    act[20:22, 1] = True
    pos[22:24] += [0.0, 0.0, 4.0]                           # the rejoin just after it (10 s margin)
    b = breakdown(t, pos, vel, vft, np.ones((T, P), bool), act, [15.0], rejoin_s=1.0)
    assert b.start_s == 2.0
    assert b.samples == (T - 4 - 2 - 1) * P
    assert b.rms_along_m == pytest.approx(2.0) and b.rms_cross_m == pytest.approx(1.0)
    assert b.mean_along_m == pytest.approx(2.0)
    base = np.sqrt(4 + 1 + 0.25)
    rejoin = np.sqrt(4 + 1 + 4.5 ** 2)
    assert b.mean_rejoin_excluded_m == pytest.approx(base)
    n = T - 7
    assert b.mean_m == pytest.approx(((n - 2) * base + 2 * rejoin) / n)
    assert b.mean_horizontal_m == pytest.approx(np.sqrt(5.0))
