"""Issue 15: the atmosphere in JSBSim (sitl.weather) against JSBSim's own outputs.

Real JSBSim, in-process (no sockets): the SITL autopilot's flight model (JsbsimFlight) in a steady
crosswind flies an L1 waypoint leg; the wind triangle (ground velocity = air velocity + wind) holds
in JSBSim's states, and the aircraft crabs asin(w / V) into a 6 m/s crosswind at 25 m/s
(13.9 deg) while its GROUND track follows the leg.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.constants import FT_TO_M
from companion.environment import EnvironmentSpec, crab_angle_rad
from sitl.jsbsim_flight import JsbsimFlight
from sitl.mavlink_surface import NavTarget
from sitl.weather import WeatherFlight, environment_flight, total_wind_enu_mps

DT = 1.0 / 120.0
V = 25.0


def _fly(env: EnvironmentSpec, seconds: float, seed: int = 7, sample_after_s: float = 40.0):
    """Fly a northbound leg from (0, 0) at 100 m; returns per-sample dicts after ``sample_after_s``."""
    fl = environment_flight(JsbsimFlight((0.0, 0.0, 100.0), 0.0, V, DT, seed), env, seed)
    tgt = NavTarget("waypoint", True, center_enu_m=(0.0, 50000.0), track_from_enu_m=(0.0, -1000.0),
                    alt_m=100.0, airspeed_mps=V)
    f = fl.sim.fdm
    out = []
    for k in range(int(seconds / DT)):
        fl.step(tgt)
        if k * DT >= sample_after_s and k % 12 == 0:
            vg = np.array([f["velocities/v-east-fps"], f["velocities/v-north-fps"], -f["velocities/v-down-fps"]]) * FT_TO_M
            out.append(dict(vg=vg, wind=total_wind_enu_mps(fl.sim), vt=f["velocities/vt-fps"] * FT_TO_M,
                            psi=f["attitude/psi-rad"], beta=f["aero/beta-rad"], x=fl.state().position_enu_m[0]))
    return fl, out


def test_crosswind_crab_and_wind_triangle():
    env = EnvironmentSpec(wind_speed_mps=6.0, wind_from_deg=270.0, wind_ramp_s=5.0)   # from the west
    np.testing.assert_allclose(env.wind_enu_mps, [6.0, 0.0, 0.0], atol=1e-12)
    fl, rows = _fly(env, 80.0)
    assert isinstance(fl, WeatherFlight)
    for r in rows:
        np.testing.assert_allclose(r["wind"], [6.0, 0.0, 0.0], atol=1e-9)       # JSBSim's total wind
        # wind triangle: |v_ground - wind| is JSBSim's true airspeed (to 0.05 m/s)
        assert abs(np.linalg.norm(r["vg"] - r["wind"]) - r["vt"]) < 0.05
    psi = np.array([r["psi"] for r in rows])
    crab = -np.degrees(np.arctan2(np.sin(psi), np.cos(psi)))      # nose left of north, into the west wind
    track = np.degrees(np.arctan2([r["vg"][0] for r in rows], [r["vg"][1] for r in rows]))
    expect = math.degrees(crab_angle_rad(V, 6.0))
    assert abs(expect - 13.9) < 0.05
    # the ground track follows the leg (L1 on ground velocity), the heading crabs into the wind
    assert np.max(np.abs(track)) < 1.0, track
    assert np.max(np.abs([r["x"] for r in rows])) < 2.0                   # cross-track, m
    # crab = asin(w/V_air) within 0.2 deg (measured 13.889 vs 13.887 deg; the airspeed loop holds 25 m/s)
    vt = np.mean([r["vt"] for r in rows])
    assert abs(vt - V) < 1.0
    assert abs(np.mean(crab) - math.degrees(math.asin(6.0 / vt))) < 0.2, (np.mean(crab), vt)


def test_turbulence_seeded_per_uav_and_gust():
    env = EnvironmentSpec(turbulence="milspec", turbulence_severity=4, turbulence_wind_20ft_mps=15.24)
    a = _fly(env, 12.0, seed=1, sample_after_s=2.0)[1]
    b = _fly(env, 12.0, seed=1, sample_after_s=2.0)[1]
    c = _fly(env, 12.0, seed=2, sample_after_s=2.0)[1]
    wa, wb, wc = (np.array([r["wind"] for r in x]) for x in (a, b, c))
    np.testing.assert_array_equal(wa, wb)                 # same seed, same turbulence
    assert np.max(np.abs(wa - wc)) > 0.1                  # another UAV seed, another realisation
    assert 0.2 < np.std(wa[:, 2]) < 5.0                   # moderate: sigma_w = 0.1 W20 = 1.5 m/s (short sample)
    g = EnvironmentSpec(gust_time_s=1.0, gust_amplitude_mps=5.0, gust_length_m=25.0, gust_from_deg=270.0)
    rows = _fly(g, 4.0, sample_after_s=0.0)[1]
    east = np.array([r["wind"][0] for r in rows])
    assert abs(east.max() - 5.0) < 0.1                    # 1-cosine peak = amplitude, after L / V = 1 s
    assert abs(east[0]) < 1e-9 and abs(east[-1]) < 1e-9   # none before, gone after 2 L / V


def test_kinematic_model_refuses_weather():
    class K:
        dt_s = DT
    with pytest.raises(ValueError, match="JSBSim"):
        environment_flight(K(), EnvironmentSpec(wind_speed_mps=3.0), 0, model="kinematic")
