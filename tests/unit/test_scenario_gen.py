"""The seeded scenario generator of the randomised tier (sitl.scenario_gen), its collision
prediction (sitl.scenario_risk) and the TOML writer (sitl.scenario_toml). Pure and fast."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from companion.isac.dmrs import DmrsConfig
from companion.isac.snr import RadarEquationSnr
from companion.scenario import ObstacleSpec, load_scenario, loads_scenario, validate
from sitl.scenario_gen import KINDS, GenOptions, generate
from sitl.scenario_risk import DETECT_MARGIN_DB, MIN_REPORTS, assess_obstacle, nominal_flight, tau_safe_s
from sitl.scenario_toml import scenario_to_toml

SEEDS = range(120)


@pytest.fixture(scope="module")
def generated():
    return [generate(s) for s in SEEDS]


def test_every_generated_scenario_is_valid_and_within_the_issue_ranges(generated):
    for g in generated:
        s = g.scenario
        validate(s)                                     # raises on an invalid scenario
        assert 3 <= len(s.uavs) <= 12
        assert len(s.obstacles) <= 3 and len(g.kinds) == len(s.obstacles) == len(g.risks)
        speeds = {seg.speed_mps for seg in s.leader.segments}
        assert len(speeds) == 1 and 20.0 <= speeds.pop() <= 40.0
        if s.sensing.snr_model == "radar":
            assert 0.01 <= s.sensing.rcs_m2 <= 1.0
        assert all(o.radius_m < s.r_s_m for o in s.obstacles)
        assert s.duration_s % s.dt_s == 0 and s.sensing.period_s == 1.0
        # the UAVs start within 2 m per axis of their VFTs
        f = nominal_flight(s)
        start = np.array([u.start_enu_m for u in s.uavs])
        assert np.abs(start - f.vft_enu_m[0]).max() <= 2.0 + 1e-3
        assert ("predicted unavoidable" in s.description) and (f"seed {g.seed}" in s.description)


@pytest.mark.parametrize("opts", [GenOptions(jsbsim=True, min_uavs=3, max_uavs=5, duration_s=(15.0, 20.0)),
                                  GenOptions(duration_s=(5.0, 8.0), min_obstacles=3)])
def test_short_missions_are_generated_too(opts):
    # found by the mesh tier: short missions made two draws' bounds cross (numpy: high - low < 0)
    for s in range(60):
        g = generate(s, opts)
        validate(g.scenario)
        assert opts.duration_s[0] <= g.scenario.duration_s <= opts.duration_s[1]
        assert all(r.verdict != "uncertain" for r in g.risks)


def test_same_seed_same_scenario_and_different_seeds_differ(generated):
    for s in (0, 7, 123):
        a, b = generate(s), generate(s)
        assert a.scenario == b.scenario and a.kinds == b.kinds
        assert [r.verdict for r in a.risks] == [r.verdict for r in b.risks]
    assert len({scenario_to_toml(g.scenario) for g in generated}) == len(generated)


def test_draw_order_is_pinned():
    # the draw order is part of the format (a kept regression seed must stay the same scenario)
    got = [(len(g.scenario.uavs), g.scenario.duration_s, g.scenario.leader.segments[0].speed_mps, g.kinds)
           for g in (generate(0), generate(1), generate(2))]
    assert got == PINNED, got


PINNED = [
    (10, 38.0, 34.0, ("overtaking",)),
    (6, 25.0, 28.7, ()),
    (11, 33.0, 32.4, ("receding", "receding")),
]


def test_coverage_of_every_kind_verdict_and_range(generated):
    kinds = Counter(k for g in generated for k in g.kinds)
    assert set(kinds) == set(KINDS), kinds
    verdicts = Counter(r.verdict for g in generated for r in g.risks)
    assert {"clear", "avoidable", "unavoidable"} <= set(verdicts) and "uncertain" not in verdicts
    assert {len(g.scenario.uavs) for g in generated} >= {3, 12}
    assert {len(g.scenario.obstacles) for g in generated} == {0, 1, 2, 3}
    assert {g.scenario.sensing.snr_model for g in generated} == {"fixed", "radar"}
    assert {g.scenario.follower.dynamics for g in generated} == {"paper", "fixedwing"}
    assert {g.scenario.follower.kind for g in generated} == {"deadbeat", "policy"}
    segs = [seg for g in generated for seg in g.scenario.leader.segments]
    assert any(abs(seg.turn_rate_rad_s) > 0 for seg in segs) and any(abs(seg.climb_rate_mps) > 0 for seg in segs)
    assert any(abs(seg.turn_rate_rad_s) > 0 and abs(seg.climb_rate_mps) > 0 for seg in segs)


def test_round_trip_through_toml(generated):
    for g in generated[:60]:
        assert loads_scenario(scenario_to_toml(g.scenario, f"seed {g.seed}")) == g.scenario
    for name in ("fixedwing", "paper", "paper_vfeo", "regress_7uav_receding"):
        s = load_scenario(name)
        assert loads_scenario(scenario_to_toml(s)) == s, name


def test_kinds_keep_their_geometry():
    opts = GenOptions(min_obstacles=1, max_obstacles=1, kinds=("pop-up",))
    n = 0
    for s in range(40):
        g = generate(s, opts)
        for o in g.scenario.obstacles:
            f = nominal_flight(g.scenario)
            k = int(round(o.appear_s / 0.1))
            d = np.linalg.norm(f.vft_enu_m[k] - np.asarray(o.position_enu_m), axis=1).min()
            if o.appear_s > 0:                       # appears inside 100 m of the nearest VFT (+2 m: grid)
                assert d <= 102.0, (s, d)
                n += 1
    assert n >= 10
    opts = GenOptions(min_obstacles=1, max_obstacles=1, kinds=("receding",))
    for s in range(20):
        g = generate(s, opts)
        f = nominal_flight(g.scenario)
        o = g.scenario.obstacles[0]
        d = np.linalg.norm(o.position_at(f.time_s)[:, None, :] - f.vft_enu_m, axis=2).min(axis=1)
        assert d[-1] > 624.6 and d[0] < 0.98 * 624.6, (s, d[0], d[-1])   # crosses the unambiguous range
        assert d[-1] > d[0] + 50.0
    for s in range(20):
        g = generate(s, GenOptions(jsbsim=True))
        assert g.scenario.follower.dynamics == "fixedwing"
        assert 23.5 <= g.scenario.leader.segments[0].speed_mps <= 30.0


# --------------------------------------------------------------------------- the prediction rule
def _with_static_on_track(scn, appear_before_s: float, miss_m: float = 0.0, t_cpa_s: float = 30.0):
    f = nominal_flight(scn)
    k = int(round(t_cpa_s / 0.1))
    x = f.vft_enu_m[k, 0] + np.array([0.0, 0.0, miss_m])
    o = ObstacleSpec("s", tuple(float(v) for v in x), (0.0, 0.0, 0.0), t_cpa_s - appear_before_s, math.inf, 1.0)
    s = replace(scn, obstacles=(o,))
    return s, assess_obstacle(s, nominal_flight(s), 0)


@pytest.fixture(scope="module")
def base():
    g = generate(0, GenOptions(min_uavs=6, max_uavs=6, max_obstacles=0, duration_s=(50, 50)))
    return replace(g.scenario, sensing=replace(g.scenario.sensing, snr_model="fixed", snr_db=20.0))


def test_rule_static_obstacle_on_track(base):
    safe = tau_safe_s(base)
    _, r = _with_static_on_track(base, 0.2)           # appears 0.2 s before: the first fix comes too late
    assert r.verdict == "unavoidable" and r.uav_id == 1
    _, r = _with_static_on_track(base, safe + 2.0)    # seen in time
    assert r.verdict == "avoidable" and r.tau_s >= safe
    _, r = _with_static_on_track(base, 0.2, miss_m=10.0)   # passes 10 m from every VFT
    assert r.verdict == "clear"
    _, r = _with_static_on_track(base, safe - 1.5)    # in the band between physics and the avoidance law
    assert r.verdict == "uncertain"


def test_rule_fewer_than_five_uavs_cannot_start_a_track(base):
    four = replace(base, uavs=base.uavs[:4], altitude_offsets_m=base.altitude_offsets_m[:4], muav_id=1)
    assert len(four.uavs) < MIN_REPORTS == 5
    _, r = _with_static_on_track(four, 15.0)
    assert r.verdict == "unavoidable" and not np.isfinite(r.detect_time_s)


def test_rule_low_rcs_is_seen_later(base):
    radar = replace(base, sensing=replace(base.sensing, snr_model="radar", rcs_m2=0.01))
    speed = base.leader.segments[0].speed_mps
    assert 15.0 * speed < 0.98 * 624.6                          # inside the sensing region at appearance
    _, r_fixed = _with_static_on_track(base, 15.0)
    _, r_radar = _with_static_on_track(radar, 15.0)
    assert r_fixed.detect_time_s == pytest.approx(15.0)         # at appearance (t_cpa 30 s - 15 s)
    # RCS 0.01 m^2: seen once 4 UAVs are within r* (model SNR = threshold + margin), all of them
    # within 2 radius_m of the target UAV 1, on the next 1 s sensing instant
    sm = RadarEquationSnr.for_config(DmrsConfig.paper_table1(), rcs_m2=0.01)
    r_star = 10 ** ((sm.snr_db(1.0) - base.sensing.min_snr_db - DETECT_MARGIN_DB) / 40.0)
    assert 250.0 < r_star < 350.0
    lo = 30.0 - r_star / speed
    hi = 30.0 - (r_star - 2 * base.radius_m) / speed + 1.0
    assert lo <= r_radar.detect_time_s <= hi, (lo, r_radar.detect_time_s, hi)


def test_bad_options_and_seeds_are_refused():
    with pytest.raises(ValueError, match="seed"):
        generate(-1)
    with pytest.raises(ValueError, match="kinds"):
        GenOptions(kinds=("nope",))
    with pytest.raises(ValueError, match="min_uavs"):
        GenOptions(min_uavs=5, max_uavs=4)
