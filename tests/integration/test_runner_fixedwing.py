"""Mission runner with the eq. (1)-(9) fixed-wing point mass (slow): 10 Hz guidance, 1 s sensing,
an obstacle head-on on u_1's path, controls inside the envelope, no collision."""

import numpy as np
import pytest

from companion.envelope import load_envelope
from companion.scenario import loads_scenario
from sitl.mission import metrics as M
from sitl.mission.runner import run_mission
from tests.unit.test_mission_runner import SHORT


def _fly(seed: int = 7):
    txt = (SHORT.replace("dt_s = 1.0", "dt_s = 0.1").replace('dynamics = "paper"', 'dynamics = "fixedwing"')
           .replace("speed_mps = 16.0", "speed_mps = 25.0").replace("[16.0, 0.0, 0.0]", "[25.0, 0.0, 0.0]")
           .replace("duration_s = 30.0", "duration_s = 40.0")
           .replace("position_enu_m = [360.0, 0.3, 50.4]", "position_enu_m = [560.0, 0.3, 50.4]"))
    return run_mission(loads_scenario(txt).replace(seed=seed))


@pytest.mark.slow
def test_fixedwing_mission_stays_inside_the_envelope():
    rec = _fly()
    assert rec["avoid_active"].any()
    env = load_envelope()
    V = np.linalg.norm(rec["uav_vel_enu_mps"][:-1], axis=2)
    assert np.all(np.abs(rec["bank_rad"]) <= env.max_bank_rad + 1e-12)
    assert np.all(rec["load_factor"] <= np.minimum(env.max_load_factor, env.stall_load_factor_at(V)) + 1e-9)
    assert np.all(rec["thrust_n"] >= 0.0) and np.all(rec["thrust_n"] <= env.max_thrust_at(V) + 1e-9)
    # the formation is re-established after the encounter (last 10 s)
    assert M.following_error(rec)[-100:].max() < 3.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8))
def test_fixedwing_avoidance_clears_the_head_on_obstacle_over_seeds(seed):
    """Regression of issue 15 item 5: with the straight-line ("instant") trigger this head-on encounter
    collided in 3 of 8 seeds (2, 3, 7: 1.66, 1.68, 0.69 m against the 2.45 m collision distance; seed 7
    was a strict xfail); the envelope-aware trigger and command (``[avoidance] reach = "auto"`` =
    ``envelope`` for fixed-wing dynamics) clear it in all 8 (minimum 2.99 m, median 5.46 m, measured
    when it landed)."""
    summ = M.summarize(_fly(seed))
    assert not summ.collision, summ.min_obstacle_distance_m
