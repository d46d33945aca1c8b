"""The replay (``sitl.mission.replay``) is the in-process runner's own pipeline: on the states
``run_mission`` flew it gives back ``run_mission``'s outputs bitwise; and the MUAV's VFTS AHEAD
look-ahead is the follower's own (a deadbeat follower's horizon, not a per-dynamics default)."""

from pathlib import Path

import numpy as np
import pytest

from companion.awpf.env import DEFAULT_LOOKAHEAD_S
from companion.pipeline.followers import follower_lookahead_s, make_follower
from companion.scenario import load_scenario
from sitl.mission.replay import differences, replay_arrays, replay_states
from sitl.mission.runner import run_mission

SCENARIO = Path(__file__).parents[1] / "integration" / "scenarios" / "identity.toml"


def _short(duration_s=20.0):
    scn = load_scenario(SCENARIO)
    return scn.replace(duration_s=duration_s, obstacles=tuple(o for o in scn.obstacles if o.appear_s < duration_s))


def test_replay_on_run_missions_states_reproduces_run_mission_bitwise():
    scn = _short()
    rec = run_mission(scn)
    T = scn.n_steps
    ra = replay_arrays(scn, replay_states(scn, rec["uav_pos_enu_m"][:T], rec["uav_vel_enu_mps"][:T]))
    np.testing.assert_array_equal(ra.v_cmd_enu_mps, rec["v_cmd_enu_mps"])
    np.testing.assert_array_equal(ra.avoid_active, rec["avoid_active"])
    np.testing.assert_array_equal(ra.vft_enu_m, rec["vft_assigned_enu_m"][:T])
    np.testing.assert_array_equal(ra.track_state_enu[..., :3], rec["est_pos_enu_m"][:T])
    np.testing.assert_array_equal(ra.track_cov[..., :3, :3], rec["est_cov_pos_m2"][:T])
    assert np.isfinite(ra.track_last_fix_s[28:, 0]).all()      # the obstacle is tracked from 14 s
    assert ra.vfeo_triggered.any()


def test_differences_names_the_field_and_the_cycles():
    scn = _short(4.0)
    ra = replay_arrays(scn, replay_states(scn, *_states(scn)))
    rec = {f: np.array(getattr(ra, f)) for f in ("v_cmd_enu_mps", "track_cov")}
    assert differences(rec, ra, tuple(rec)) == {}
    rec["v_cmd_enu_mps"][3, 1, 2] += 1e-12
    rec["track_cov"] = rec["track_cov"][:5]
    assert differences(rec, ra, tuple(rec)) == {"v_cmd_enu_mps": [3], "track_cov": [5, 6, 7]}


def _states(scn):
    rec = run_mission(scn)
    return rec["uav_pos_enu_m"][:scn.n_steps], rec["uav_vel_enu_mps"][:scn.n_steps]


def test_replay_refuses_an_incomplete_formation():
    scn = _short(4.0)
    pos, vel = _states(scn)
    pos = pos.copy()
    pos[2, 1] = np.nan
    with pytest.raises(ValueError, match="missing"):
        replay_states(scn, pos, vel)
    with pytest.raises(ValueError, match=r"\[T, 5, 3\]"):
        replay_states(scn, pos[:, :4], vel[:, :4])


@pytest.mark.parametrize("dynamics,dt_s,expect_s", [("paper", 0.5, 0.5), ("paper", 1.0, 1.0), ("fixedwing", 0.5, 2.0)])
def test_vfts_ahead_use_the_deadbeat_followers_own_horizon(dynamics, dt_s, expect_s):
    base = load_scenario(SCENARIO)
    scn = base.replace(dt_s=dt_s, follower=base.follower.__class__(**{**base.follower.__dict__, "kind": "deadbeat",
                                                                       "dynamics": dynamics}))
    f = make_follower(scn)
    assert follower_lookahead_s(f, scn) == f.lookahead_s == expect_s
    # the per-dynamics default the MUAV used to publish AHEAD with differs for paper at dt 0.5 s
    assert (DEFAULT_LOOKAHEAD_S[dynamics] != expect_s) == (dynamics == "paper" and dt_s != 1.0)


def _air_scenario(duration_s=30.0):
    """fixedwing_wind (the leader in the air mass, 6 m/s wind) without navigation errors (the replay
    reads the recorded states, which are the truth) and without obstacles, ``duration_s`` s."""
    import dataclasses

    scn = load_scenario("fixedwing_wind")
    env = dataclasses.replace(scn.environment, gps_noise_m=0.0, gps_hz=0.0, gps_common_fraction=0.0)
    return scn.replace(duration_s=duration_s, obstacles=(), environment=env)


def test_replay_of_an_air_mass_leader_mission_advances_the_leader_as_the_runner():
    # issue 15: the replay used to fly the precomputed (calm) ground path in a speed_reference = "air"
    # mission; with the recorded air data it advances the air-mass leader with the runner's own call
    scn = _air_scenario()
    assert scn.leader.speed_reference == "air"
    rec = run_mission(scn)
    T = scn.n_steps
    air = rec["uav_airspeed_mps"][:T], rec["uav_yaw_rad"][:T]
    assert np.all((air[0] > 15.0) & (air[0] < 40.0))       # m/s, airspeeds (finite)
    ra = replay_arrays(scn, replay_states(scn, rec["uav_pos_enu_m"][:T], rec["uav_vel_enu_mps"][:T],
                                          airspeed_mps=air[0], yaw_rad=air[1]))
    np.testing.assert_array_equal(ra.vft_enu_m, rec["vft_assigned_enu_m"][:T])
    np.testing.assert_array_equal(ra.v_cmd_enu_mps, rec["v_cmd_enu_mps"])
    # the calm ground path (what the replay flew before) is metres off by the end: the check can fail
    ground = replay_arrays(scn, replay_states(scn, rec["uav_pos_enu_m"][:T], rec["uav_vel_enu_mps"][:T],
                                              leader_path=scn.leader.path(scn.duration_s + 5.0)))
    assert np.max(np.linalg.norm(ground.vft_enu_m[-1] - ra.vft_enu_m[-1], axis=1)) > 1.0      # m
    with pytest.raises(ValueError, match="air"):
        replay_states(scn, rec["uav_pos_enu_m"][:T], rec["uav_vel_enu_mps"][:T])
