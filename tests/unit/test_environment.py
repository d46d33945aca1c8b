"""Issue 15: the scenario's [environment] table (companion.environment) and the sitl flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.environment import EnvironmentSpec, crab_angle_rad, wind_from_to_enu
from companion.scenario import SCENARIO_DIR, load_scenario, loads_scenario
from sitl.environment_args import environment_argv, environment_from_args
from sitl.scenario_toml import scenario_to_toml


def test_wind_from_convention():
    np.testing.assert_allclose(wind_from_to_enu(6.0, 0.0), [0.0, -6.0, 0.0], atol=1e-12)     # north wind -> south
    np.testing.assert_allclose(wind_from_to_enu(6.0, 270.0, 1.0), [6.0, 0.0, 1.0], atol=1e-12)  # west wind -> east
    assert math.degrees(crab_angle_rad(25.0, 6.0)) == pytest.approx(13.886, abs=1e-3)
    with pytest.raises(ValueError):
        crab_angle_rad(5.0, 6.0)


@pytest.mark.parametrize("table, msg", [
    ({"wind_speed_mps": -1.0}, "environment.wind_speed_mps: must be in"),
    ({"wind_speed_mps": "6"}, "environment.wind_speed_mps: must be a number"),
    ({"wind_speed_mps": float("nan")}, "environment.wind_speed_mps: must be finite"),
    ({"turbulence": "dryden"}, "environment.turbulence: must be one of"),
    ({"turbulence_severity": 8}, "environment.turbulence_severity"),
    ({"turbulence_severity": 2.5}, "environment.turbulence_severity"),
    ({"gps_hz": 0.01}, "environment.gps_hz"),
    ({"gps_noise": 1.0}, "unknown key"),
    ({"gps_lag_ms": True}, "environment.gps_lag_ms: must be a number"),
])
def test_bad_values_name_the_key(table, msg):
    with pytest.raises(ValueError, match=msg.replace(".", r"\.").replace("(", r"\(")):
        EnvironmentSpec.from_dict(table)


def test_default_is_calm_and_exact():
    e = EnvironmentSpec()
    assert not e.has_weather and not e.has_navigation_error
    assert EnvironmentSpec(gps_noise_m=1.0).has_navigation_error
    assert EnvironmentSpec(turbulence="milspec").has_turbulence
    assert not EnvironmentSpec(turbulence="milspec", turbulence_severity=0).has_weather


def test_shipped_wind_scenario_and_round_trip():
    s = load_scenario(SCENARIO_DIR / "fixedwing_wind.toml")
    e = s.environment
    assert e.wind_speed_mps == 6.0 and e.turbulence == "milspec" and e.gps_noise_m == 1.0
    # a crosswind to the main (east-west) leg: the wind blows along north/south
    w = e.wind_enu_mps
    assert abs(w[0]) < 1e-9 and abs(abs(w[1]) - 6.0) < 1e-9
    assert loads_scenario(scenario_to_toml(s)) == s
    assert load_scenario(SCENARIO_DIR / "fixedwing.toml").environment == EnvironmentSpec()


def test_flags_round_trip():
    from sitl.autopilot import build_parser
    env = EnvironmentSpec(wind_speed_mps=6.0, wind_from_deg=180.0, turbulence="tustin", gust_time_s=10.0,
                          gust_amplitude_mps=4.0, gps_noise_m=1.0, gps_lag_ms=100.0)
    args = build_parser().parse_args(environment_argv(env))
    assert environment_from_args(args) == env
    assert environment_argv(EnvironmentSpec()) == []
