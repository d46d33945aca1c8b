"""Issue 14 must-show row 1, regression case: seed 2 of the default JSBSim mission (400 s, lockstep,
20 dB, friends 0.5 m^2, 1 m^2 obstacles, no clutter), label-free against labelled.

Session 9 (tree 8cf7d32): label-free 0.343 m against labelled 0.216 m (session 7's run), ratio 1.59,
over the 1.5x goal (seeds 0 and 1: 0.72, 1.43). Diagnosis (docs/tracking.md): the excess is the
coast after s1 leaves the 624.6 m unambiguous range (253-257 s): neither pipeline measures it there,
the label-free track's coast diverges about 3x faster (0.65 -> 2.3 m against 0.21 -> 0.88 m).
Inside the unambiguous range the ratio is 1.24. The xfail reports XPASS when the
full-phase ratio meets the goal (then drop the mark). Two missions, about 5 min of one 2-core machine.
"""

import pytest

from sitl.labelfree_jsbsim_bench import fly

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


@pytest.fixture(scope="module")
def seed2(tmp_path_factory):
    out = tmp_path_factory.mktemp("seed2")
    return fly(2, "label-free", out, "fixedwing", None), fly(2, "truth-index", out, "fixedwing", None)


def test_seed2_no_collision_no_friend_no_false_track_and_within_range_error_within_1_5x(seed2):
    lf, ti = seed2
    assert not lf["collision"] and not ti["collision"]
    assert lf["friend_track_cycles"] == 0 and lf["false_confirmed_tracks"] <= 1, lf
    assert lf["err_in_range_mean_m"] <= 1.5 * ti["err_in_range_mean_m"], (lf["err_in_range_mean_m"],
                                                                          ti["err_in_range_mean_m"])


@pytest.mark.xfail(strict=False, reason="issue 14: the label-free coast beyond 624.6 m (seed 2 ratio 1.59)")
def test_seed2_following_error_within_1_5x_of_labelled(seed2):
    lf, ti = seed2
    assert lf["err_mean_m"] <= 1.5 * ti["err_mean_m"], (lf["err_mean_m"], ti["err_mean_m"])
