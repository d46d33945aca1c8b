"""The one referee (sitl.referee) against closed forms."""

import numpy as np
import pytest

from sitl import referee as R


def test_segment_min_distance_closed_forms():
    d0 = np.array([[-10.0, 1.0, 0.0], [5.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    d1 = np.array([[10.0, 1.0, 0.0], [6.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    # through the perpendicular foot (1), receding (the start, 5), no motion (5)
    np.testing.assert_allclose(R.segment_min_distance(d0, d1), [1.0, 5.0, 5.0], atol=1e-12)
    assert np.isnan(R.segment_min_distance([np.nan, 0, 0], [1.0, 0, 0]))


def test_collision_distance_is_radius_plus_half_span():
    cd = R.collision_distance_m([1.0, 2.0], [1.4478, 0.5, 3.0])
    np.testing.assert_allclose(cd, [[2.4478, 1.5, 4.0], [3.4478, 2.5, 5.0]])


def _crossing(miss_m: float, T: int = 11):
    """UAV 0 flies east through x = 0 at 20 m/s (samples 1 s apart, none closer than 10 m in x);
    the static obstacle sits ``miss_m`` north of its track at x = 0; UAV 1 stays 500 m away."""
    t = np.arange(T, dtype=float)
    u = np.zeros((T, 2, 3))
    u[:, 0, 0] = -100.0 + 20.0 * t - 10.0          # x = -110 ... 90: samples at -10 and +10, never 0
    u[:, 1] = [0.0, 500.0, 0.0]
    o = np.tile(np.array([[0.0, miss_m, 0.0]]), (T, 1, 1))
    return t, u, o


def test_between_sample_closest_approach_sees_a_crossing_the_samples_miss():
    _, u, o = _crossing(2.0)
    sample = np.linalg.norm(o[:, :, None] - u[:, None], axis=3)
    assert sample[:, 0, 0].min() == pytest.approx(np.hypot(10.0, 2.0))
    dmin = R.obstacle_min_distances(u, o)
    assert dmin.shape == (1, 2)
    assert dmin[0, 0] == pytest.approx(2.0, abs=1e-12) and dmin[0, 1] == pytest.approx(498.0)
    cd = R.collision_distance_m([1.0], [1.4478, 1.4478])
    hits = R.collision_hits(u, o, cd)
    assert hits.tolist() == [[6, 0, 0]]             # the segment (5, 6] holds x = 0
    _, u3, o3 = _crossing(3.0)
    assert len(R.collision_hits(u3, o3, cd)) == 0


def test_a_nan_end_uses_the_sample_distance():
    _, u, o = _crossing(2.0)
    o[:6] = np.nan                                  # the obstacle appears at sample 6 (x = +10)
    d = R.obstacle_distances(u, o)
    assert np.isnan(d[:6]).all()
    assert d[6, 0, 0] == pytest.approx(np.hypot(10.0, 2.0))
    prev = R.step_obstacle_distances(u[5], o[5], u[6], o[6])
    np.testing.assert_array_equal(prev, d[6])
    assert R.step_obstacle_distances(None, None, u[6], o[6])[0, 0] == pytest.approx(np.hypot(10.0, 2.0))
    assert np.isinf(R.obstacle_min_distances(u[:6], o[:6])).all()


def test_inter_uav_minimum_between_samples_and_from_start():
    T = 11
    u = np.zeros((T, 3, 3))
    u[:, 0, 0] = -50.0 + 10.0 * np.arange(T) - 5.0      # east, samples at x = +-5, never 0
    u[:, 1, 0] = 50.0 - 10.0 * np.arange(T) + 5.0       # west, head-on, 3 m to the north
    u[:, 1, 1] = 3.0
    u[:, 2] = [0.0, 1000.0, 0.0]
    m, pair = R.inter_uav_min_distance(u)
    assert m == pytest.approx(3.0, abs=1e-12) and pair == (0, 1)
    # they pass between samples 5 and 6 (x gap 110 - 20 k); from sample 6 on they recede, so the
    # sample at 6 (x gap 10 m) is the minimum
    m6, _ = R.inter_uav_min_distance(u, 6)
    assert m6 == pytest.approx(np.hypot(10.0, 3.0), rel=1e-12)
    assert R.inter_uav_min_distance(u[:, :1]) == (float("inf"), (-1, -1))
    u[:, 1] = np.nan                                     # a lost UAV never counts
    m, pair = R.inter_uav_min_distance(u)
    assert pair == (0, 2) and m == pytest.approx(1000.0, abs=1e-9)   # UAV 0 passes x = 0 between samples


def test_an_obstacle_that_appears_or_disappears_between_samples_is_checked_while_it_exists():
    t, u, o = _crossing(2.0)                    # UAV 0 passes x = 0 at t = 5.5 s
    motion = R.ObstacleMotion.of([[0.0, 0.0, 0.0]], [5.25], [None])
    o[:6] = np.nan                              # sampled truth: absent at t = 5, present at 6
    d = R.obstacle_distances(u, o, t, motion)
    assert d[6, 0, 0] == pytest.approx(2.0, abs=1e-12)          # it exists from 5.25 s: the pass counts
    assert R.obstacle_distances(u, o)[6, 0, 0] == pytest.approx(np.hypot(10.0, 2.0))   # samples only
    late = R.ObstacleMotion.of([[0.0, 0.0, 0.0]], [5.75], [None])
    # appears at 5.75 s, UAV at x = +5 then: |(5, 2)|
    assert R.obstacle_distances(u, o, t, late)[6, 0, 0] == pytest.approx(np.hypot(5.0, 2.0))
    t, u, o = _crossing(2.0)
    o[6:] = np.nan                              # gone at 6: disappears at 5.4 s (before the pass)
    gone = R.ObstacleMotion.of([[0.0, 0.0, 0.0]], [0.0], [5.4])
    assert R.obstacle_distances(u, o, t, gone)[6, 0, 0] == pytest.approx(np.hypot(2.0, 2.0))
    assert R.obstacle_min_distances(u, o, t, gone)[0, 0] == pytest.approx(np.hypot(2.0, 2.0))
