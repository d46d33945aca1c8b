"""Scenario loader: the shipped paper scenario and strict validation (ValueError naming the field)."""

import math

import numpy as np
import pytest

from companion.scenario import SCENARIO_DIR, load_scenario, loads_scenario

PAPER_TEXT = (SCENARIO_DIR / "paper.toml").read_text()


def test_paper_scenario_values():
    s = load_scenario("paper")
    assert s.uav_ids == (1, 2, 3, 4, 5) and s.muav_id == 1
    assert s.uavs[0].start_enu_m == (0.0, 20.0, 0.0) and s.uavs[4].start_enu_m == (5.0, 15.0, 0.0)
    assert (s.duration_s, s.radius_m, s.r_min_m, s.r_s_m, s.zeta_m) == (400.0, 20.0, 5.0, 5.0, 0.5)
    s2, s1 = s.obstacles
    assert s2.position_enu_m == (90.0, 160.0, 70.0) and s2.velocity_enu_mps == (-10.0, -20.0, -10.0)
    assert (s2.appear_s, s2.disappear_s) == (1.0, 6.0)
    assert s1.position_enu_m == (172.0, 113.0, 94.0) and s1.appear_s == 270.0 and math.isinf(s1.disappear_s)
    # the designed leader path: starts at [100,100,50], 16 m/s, and is near s1 at 281 s (within r_f + 5 m)
    p = s.leader.path(401.0)
    np.testing.assert_allclose(p.position(0.0), [100.0, 100.0, 50.0])
    np.testing.assert_allclose(np.linalg.norm(p.vel_enu_mps[:, :2], axis=1), 16.0, atol=1e-9)
    assert np.linalg.norm(p.position(281.0) - s1.position_at(281.0)) < s.radius_m + 5.0
    assert np.min(np.linalg.norm(p.pos_enu_m[:, :2], axis=1)) > 140.0   # far from the ENU origin


@pytest.mark.parametrize("old,new,field", [
    ("radius_m = 1.0", "radius_m = -1.0", "obstacle[0].radius_m"),
    ("id = 2\n", "id = 1\n", "unique"),
    ("appear_s = 270.0", "appear_s = 400.0", "obstacle[1].appear_s"),
    ("appear_s = 270.0", "appear_s = nan", "obstacle[1].appear_s"),
    ("zeta_m = 0.5", "zeta_m = 0.0", "zeta_m"),
    ("muav_id = 1", "muav_id = 9", "muav_id"),
    ("disappear_s = 6.0", "disappear_s = 0.5", "obstacle[0].disappear_s"),
    ("snr_model = \"fixed\"", "snr_model = \"magic\"", "sensing.snr_model"),
    ("k1 = 1.0", "k1 = 1.0\nbogus = 3", "unknown key"),
    ("start_enu_m = [20.0, 0.0, 0.0]", "start_enu_m = [20.0, 0.0]", "uav[1].start_enu_m"),
    ("radius_m = 20.0", "radius_m = 2.0", "r_min_m"),
])
def test_impossible_values_raise_naming_the_field(old, new, field):
    assert old in PAPER_TEXT
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        loads_scenario(PAPER_TEXT.replace(old, new, 1))


def test_missing_file_and_bad_toml():
    with pytest.raises(ValueError, match="not found"):
        load_scenario("does-not-exist")
    with pytest.raises(ValueError, match="TOML"):
        loads_scenario("name = ")
