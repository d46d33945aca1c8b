"""Issue 14: the merge credits the MUAV's label-free tracks (recorded by the tracker's id, no truth)
to obstacles with the world's truth; counts of false / friend tracks; the false-track classes."""

import numpy as np

from sitl.labelfree_jsbsim_bench import diagnose
from sitl.mission.labelfree_record import credit, merge_labelfree, track_counts


def test_credit_is_the_optimal_assignment_within_the_match_distance():
    obs = np.array([[0.0, 0, 0], [100.0, 0, 0], [np.nan] * 3])
    tr = np.array([[99.0, 0, 0], [1.0, 0, 0], [50.0, 0, 0], [np.nan] * 3])
    np.testing.assert_array_equal(credit(obs, tr), [1, 0, -1, -1])
    # two tracks near one obstacle: one credited, the other is not (a split track)
    np.testing.assert_array_equal(credit(obs[:1], np.array([[2.0, 0, 0], [0.5, 0, 0]])), [-1, 0])
    np.testing.assert_array_equal(credit(np.full((1, 3), np.nan), tr), [-1] * 4)


def _muav(T=4, S=3):
    ids = np.full((T, S), np.nan)
    st = np.full((T, S, 6), np.nan)
    cov = np.full((T, S, 6, 6), np.nan)
    ids[1:, 0] = 7                                   # on obstacle 0
    st[1:, 0, :3] = [0.3, 0.0, 0.0]
    ids[2:, 1] = 9                                   # 3 m from UAV 0: a friend track
    st[2:, 1, :3] = [500.0, 3.0, 0.0]
    ids[3, 2] = 12                                   # nowhere: a ghost
    st[3, 2, :3] = [300.0, 300.0, 0.0]
    cov[np.isfinite(ids)] = np.eye(6) * 0.04
    return {"lf_track_id": ids, "lf_track_state_enu": st, "lf_track_cov": cov, "lf_track_last_fix_s": ids * 0}


def test_merge_fills_the_obstacle_indexed_arrays_and_counts_false_and_friend_tracks():
    T = 4
    a = {"obstacle_pos_enu_m": np.zeros((T, 1, 3)), "uav_pos_enu_m": np.tile([[500.0, 0, 0], [520.0, 0, 0]], (T, 1, 1))}
    m = _muav(T)
    merge_labelfree(a, m, np.arange(T), np.ones(T, bool), T, 1)
    assert np.isnan(a["obstacle_est_enu_m"][0]).all()
    np.testing.assert_allclose(a["obstacle_est_enu_m"][1:, 0], [[0.3, 0, 0]] * 3)
    np.testing.assert_allclose(a["obstacle_eps_p_m"][1:, 0], np.sqrt(0.12))
    np.testing.assert_array_equal(a["lf_track_obstacle"][3], [0, -1, -1])
    np.testing.assert_array_equal(a["lf_track_friend"][3], [0, 1, 0])
    c = track_counts(a)
    assert c == {"confirmed_track_ids": 3, "false_confirmed_tracks": 2, "false_track_ids": [9, 12],
                 "friend_track_cycles": 2, "unmatched_confirmed_cycles": 2}
    kinds = {d["track"]: d["class"] for d in (diagnose(a, t, 0.5) for t in c["false_track_ids"])}
    assert kinds == {"T9": "friend", "T12": "ghost"}


def test_a_labelled_run_is_left_alone():
    a = {"obstacle_est_enu_m": np.ones((2, 1, 3))}
    merge_labelfree(a, {}, np.arange(2), np.ones(2, bool), 2, 1)
    assert set(a) == {"obstacle_est_enu_m"} and track_counts(a) == {}
