"""The full 400 s paper scenario in one process (slow): no collision, determinism of the whole mission."""

from dataclasses import replace

import numpy as np
import pytest

from companion.scenario import load_scenario
from sitl.mission import metrics as M
from sitl.mission.runner import run_mission


@pytest.mark.slow
def test_paper_mission_deadbeat_no_collision_and_deterministic():
    s = load_scenario("paper")
    s = s.replace(follower=replace(s.follower, kind="deadbeat"))
    a = run_mission(s)
    summ = M.summarize(a)
    assert not summ.collision, summ.min_obstacle_distance_m
    assert summ.inter_uav_min_m >= s.r_min_m - 1e-6
    assert a["avoid_active"].any()            # s1 crosses a VFT track: avoidance acts
    _check_paper_avoidance(summ)
    b = run_mission(s)
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.slow
def test_paper_mission_with_the_shipped_policy_no_collision():
    from companion.awpf.policy import PolicyError, load_policy

    try:
        load_policy("paper")
    except PolicyError as exc:
        pytest.skip(f"no shipped AWPF paper policy: {exc}")
    s = load_scenario("paper")
    a = run_mission(s)
    summ = M.summarize(a)
    assert a.meta["follower"] == "shipped:paper"
    assert not summ.collision, summ.min_obstacle_distance_m
    assert summ.inter_uav_min_m >= s.r_min_m - 1e-6
    assert summ.following_start_s <= 20.0          # the chase ends (all e_d < 3 m)
    _check_paper_avoidance(summ)
    b = run_mission(s)
    np.testing.assert_array_equal(a["uav_pos_enu_m"], b["uav_pos_enu_m"])


def _check_paper_avoidance(summ):
    """Section VI-C as designed (paper.toml): s2 triggers avoidance at 2 s in the chase; s1 is avoided
    for ~40-50 s around 281-330 s with a maximum following error <= 2.92 m, back to the
    pre-avoidance level within 15 s."""
    chase = [e for e in summ.episodes if e.start_s < 50]
    foll = [e for e in summ.episodes if e.start_s >= 250]
    assert chase and chase[0].start_s == 2.0
    assert foll, summ.episodes
    assert 272.0 <= foll[0].start_s <= 290.0 and 310.0 <= foll[-1].end_s <= 340.0, foll
    assert max(e.max_error_m for e in foll) <= 2.92
    assert 0.0 <= foll[-1].recovered_s <= 15.0
