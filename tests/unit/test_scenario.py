"""Scenario loader: the shipped paper scenario and strict validation (ValueError naming the field)."""

import math
import re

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
    p = s.leader.path(401.0)
    np.testing.assert_allclose(p.position(0.0), [100.0, 100.0, 50.0])
    assert np.min(np.linalg.norm(p.pos_enu_m[:, :2], axis=1)) > 140.0   # far from the ENU origin


def test_paper_leader_path_design():
    """The designed leader (paper.toml header): 16 m/s racetrack (lateral acceleration <= 0.6 m/s^2),
    slow-down to s1's velocity at 254-274 s; on the nominal VFTs (eq. 10-12) s1 is within r_s of u_3's
    VFT from ~280 s to ~330 s (closest 3-4 m: a deviation of ~1-2 m keeps r_s) and >= 15 m from the others."""
    from sitl.mission.runner import nominal_targets

    s = load_scenario("paper")
    p = s.leader.path(401.0)
    t = np.arange(len(p.pos_enu_m)) * p.dt_s
    vh = np.linalg.norm(p.vel_enu_mps[:, :2], axis=1)
    np.testing.assert_allclose(vh[t < 254.0 - 1e-9], 16.0, atol=1e-9)
    s1 = s.obstacles[1]
    late = t > 274.0 + 1e-9
    np.testing.assert_allclose(p.vel_enu_mps[late] - np.asarray(s1.velocity_enu_mps), 0.0, atol=0.3)
    chi = np.unwrap(np.arctan2(p.vel_enu_mps[:, 1], p.vel_enu_mps[:, 0]))
    lat = vh[1:] * np.abs(np.diff(chi)) / p.dt_s
    assert lat.max() <= 0.6 + 1e-6
    ts = np.arange(262.0, 400.0, 0.5)
    d = np.array([np.linalg.norm(nominal_targets(s, p, tt).targets_enu_m - s1.position_at(tt), axis=1) for tt in ts])
    inside = ts[d[:, 2] < s.r_s_m]
    assert 276.0 <= inside[0] <= 286.0 and 325.0 <= inside[-1] <= 336.0, (inside[0], inside[-1])
    assert 3.0 <= d[:, 2].min() <= 4.0
    assert np.delete(d, 2, axis=1).min() >= 15.0


def test_leader_speed_ramp_is_exact_on_a_straight_segment():
    text = PAPER_TEXT
    s = load_scenario("paper")
    seg = s.leader.segments[5]
    assert seg.speed_end_mps is not None
    p = s.leader.path(300.0)
    t0 = sum(g.duration_s for g in s.leader.segments[:5])
    d = np.linalg.norm(p.position(t0 + seg.duration_s)[:2] - p.position(t0)[:2])
    assert d == pytest.approx(0.5 * (seg.speed_mps + seg.speed_end_mps) * seg.duration_s, rel=1e-6)
    assert np.hypot(*p.velocity(t0 + seg.duration_s + 0.5)[:2]) == pytest.approx(seg.speed_end_mps, rel=1e-9)
    with pytest.raises(ValueError, match=r"leader.segment\[5\].speed_end_mps"):
        loads_scenario(re.sub(r"speed_end_mps = [0-9.]+", "speed_end_mps = -1.0", text))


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
