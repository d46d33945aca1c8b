"""The pure parts of scripts/bench_autopilots.py (issue 12): the pair check and the flights."""

from sitl.mission.bench_autopilots import TOLERANCE, compare, flights, table


def _row(name, base, fe, p95, status="ok", collisions=0):
    return {"flight": name, "pair": "p", "baseline": base, "status": status, "uavs": 6, "duration_s": 400.0,
            "origins_apart_m": 0.0 if base else 500.0, "following_error_mean_m": fe, "following_error_p95_m": p95,
            "min_separation_m": 3.0, "collisions": collisions, "wall_s": 1.0, "load_1min": 1.0}


def test_compare_is_within_ten_percent_on_mean_and_p95_with_no_collision_and_both_flown():
    b = _row("a", True, 1.0, 2.0)
    assert compare(b, _row("b", False, 1.0 + 0.99 * TOLERANCE, 2.0 * (1 - 0.99 * TOLERANCE)))["ok"]
    assert not compare(b, _row("b", False, 1.0 + 1.01 * TOLERANCE, 2.0))["ok"]          # mean out
    assert not compare(b, _row("b", False, 1.0, 2.0 * (1 + 1.01 * TOLERANCE)))["ok"]    # p95 out
    assert not compare(b, _row("b", False, 1.0, 2.0, collisions=1))["ok"]
    assert not compare(b, _row("b", False, 1.0, 2.0, status="failed: cycle 3"))["ok"]
    assert not compare(_row("a", True, None, None), _row("b", False, 1.0, 2.0))["ok"]
    r = compare(b, _row("b", False, 1.05, 1.9))
    assert abs(r["mean_ratio"] - 1.05) < 1e-12 and abs(r["p95_ratio"] - 0.95) < 1e-12


def test_flights_pair_six_uavs_origins_and_the_px4_dialect():
    f = {x.name: x for x in flights()}
    assert f["origins-common"].args == ("--uavs", "6", "--ekf-origin-spread", "0")
    assert f["origins-500m"].args == ("--uavs", "6", "--ekf-origin-spread", "250")
    assert f["ardupilot"].args == () and f["px4"].args == ("--dialect", "px4")
    assert [x.baseline for x in flights()] == [True, False, True, False]
    rows = [_row("a", True, 1.0, 2.0), _row("b", False, 1.0, 2.0, status="failed: no DONE")]
    rows[1].update(compare(rows[0], rows[1]))
    t = table(rows).splitlines()
    assert len(t) == 4 and "| failed |" in t[3] and "| NO |" in t[3]
