"""The weather / avoidance bench tables (issue 15): condition sets, the deterministic-condition rule,
the navigation share of the fix-error budget, the avoidance page built from per-scenario rows."""

from __future__ import annotations

import json
import math

import pytest

from companion.scenario import load_scenario
from sitl.mission import bench_avoidance as BA
from sitl.mission.bench_weather import crosswind, fix_lines, following_lines, mean_ci
from sitl.mission.bench_weather_jsbsim import is_random, jsbsim_conditions, jsbsim_following_table


def test_jsbsim_conditions_cover_the_issue_and_all_is_fixedwing_wind():
    scn = load_scenario("fixedwing")
    c = jsbsim_conditions(crosswind(scn))
    assert list(c) == ["calm", "crosswind 6 m/s", "turbulence moderate", "GPS noise 1 m", "all (wind + turb. + GPS)"]
    assert [is_random(e) for e in c.values()] == [False, False, True, True, True]
    wind_env = load_scenario("fixedwing_wind").environment
    allc = c["all (wind + turb. + GPS)"]
    for f in ("wind_speed_mps", "wind_from_deg", "turbulence", "turbulence_severity", "turbulence_wind_20ft_mps",
              "gps_noise_m", "gps_hz"):
        assert getattr(allc, f) == getattr(wind_env, f), f


def test_jsbsim_table_flies_deterministic_conditions_once_and_uses_the_cache(tmp_path, monkeypatch):
    scn = load_scenario("fixedwing")
    flown = []

    def fake_fly(sc, out_dir, duration_s, uavs):
        flown.append((sc.environment.has_turbulence, sc.seed, sc.follower.kind))
        return {"following_error_mean_m": 1.0 + sc.seed, "status": "ok"}

    monkeypatch.setattr("sitl.mission.bench_weather_jsbsim.fly", fake_fly)
    cache: dict = {}
    conds = jsbsim_conditions(crosswind(scn))
    args = (scn, conds, [0, 1, 2], ("deadbeat",), 60.0, 3, tmp_path, lambda: cache, cache.__setitem__, mean_ci)
    rows = jsbsim_following_table(*args)
    assert len(flown) == 1 + 1 + 3 + 3 + 3
    by = {r["condition"]: r for r in rows}
    assert by["calm"]["per_seed_m"] == [1.0] and by["calm"]["deterministic"]
    assert by["turbulence moderate"]["per_seed_m"] == [1.0, 2.0, 3.0]
    assert by["turbulence moderate"]["ci95_m"] == pytest.approx(4.303 * 1.0 / math.sqrt(3))
    flown.clear()
    again = jsbsim_following_table(*args)
    assert [r["per_seed_m"] for r in again] == [r["per_seed_m"] for r in rows] and flown == []  # from the cache


def test_fix_lines_state_the_navigation_share():
    fx = [dict(nav_sigma_m=0.0, fixes=10, trials=10, rmse_m=0.1, rmse_lo_m=0.09, rmse_hi_m=0.11, crlb_m=0.1,
               crlb_nav_m=0.1, nav_range_sigma_m=0.0, range_sigma_m=0.003),
          dict(nav_sigma_m=1.0, fixes=10, trials=10, rmse_m=1.0, rmse_lo_m=0.9, rmse_hi_m=1.1, crlb_m=0.1,
               crlb_nav_m=0.2, nav_range_sigma_m=1.0, range_sigma_m=0.003)]
    text = "\n".join(fix_lines("absolute", fx))
    assert "| 1 | 10 | 1.000 | 0.900-1.100 | 0.100 | 0.200 | 75.00 % | 99.00 % |" in text
    assert "deterministic" in "\n".join(following_lines("t", [dict(condition="calm", follower="f", mean_m=1.0,
                                                                     ci95_m=float("nan"), per_seed_m=[1.0],
                                                                     deterministic=True)]))


def test_avoidance_page_keeps_the_other_scenarios_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(BA, "rows_path", lambda name: tmp_path / f"{name}.json")
    calm = [dict(law="paper", seed=0, min_obstacle_distance_m={"s1": 0.22}, collision=True)]
    wind = [dict(law="envelope", seed=0, min_obstacle_distance_m={"s1": 5.5}, collision=False)]
    BA.save_rows("fixedwing", calm, "cmd a", 5.0, "calm notes")
    BA.save_rows("fixedwing_wind", wind, "cmd b", 5.0, "wind notes")
    page = BA.page_sections("fixedwing_wind")
    assert page.index("`fixedwing_wind`") < page.index("`fixedwing`")
    assert "| envelope | s1 | 5.50 |" in page and "| paper | s1 | 0.22 |" in page and "0/1 | 1/1 |" in page
    assert "(an earlier run, merged)" in page.split("### Scenario `fixedwing`")[1]
    assert json.loads((tmp_path / "fixedwing.json").read_text())["command"] == "cmd a"


def test_paired_lines_difference_per_seed():
    from sitl.mission.bench_weather import paired_lines
    follow = [dict(condition="c", follower="policy", per_seed_m=[3.0, 3.2, 3.4], deterministic=False),
              dict(condition="c", follower="deadbeat", per_seed_m=[2.9, 3.0, 3.3], deterministic=False)]
    text = "\n".join(paired_lines(follow))
    assert "| c | 3 | +0.133 | ±0.143 | +0.100, +0.200, +0.100 |" in text
