"""The full 400 s paper scenario in one process (slow): no collision, determinism of the whole mission."""

from dataclasses import replace

import numpy as np
import pytest

from companion.mission import metrics as M
from companion.mission.runner import run_mission
from companion.scenario import load_scenario


@pytest.mark.slow
def test_paper_mission_deadbeat_no_collision_and_deterministic():
    s = load_scenario("paper")
    s = s.replace(follower=replace(s.follower, kind="deadbeat"))
    a = run_mission(s)
    summ = M.summarize(a)
    assert not summ.collision, summ.min_obstacle_distance_m
    assert summ.inter_uav_min_m >= s.r_min_m - 1e-6
    assert a["avoid_active"].any()            # s1 crosses a VFT track: avoidance acts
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
    b = run_mission(s)
    np.testing.assert_array_equal(a["uav_pos_enu_m"], b["uav_pos_enu_m"])
