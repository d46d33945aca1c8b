"""Input audit of the public fusion functions: wrong shapes, NaN/inf, too few UAVs, zero variances raise
a ValueError naming the problem (or give the documented inf bound), never finite garbage."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import absolute as ab
from companion.fusion import formation_crlb as fc
from companion.fusion import obstacle as ob
from companion.fusion import twls, vfeo, vft
from companion.records import ObstacleEstimate
from tests.unit.fusion_cases import S_TRUE, SD_TRUE, formation, reports

NAN = np.nan
U, UD = formation(0.0)
RV = np.full(5, 7e-6)
LP, LV = np.array([0.0, 0.0, 100.0]), np.array([25.0, 0.0, 0.0])


def _problem():
    cur = vft.vft_positions(LP, 20.0, vft.uniform_angles(5))
    return vfeo.VfeoProblem(obstacle_pos=S_TRUE, obstacle_vel=SD_TRUE, leader_pos=LP, leader_vel=LV,
                            current_pos=cur, range_var=RV, rate_var=RV), cur


BAD = [
    ("uniform_angles 0", lambda: vft.uniform_angles(0), "n_uavs"),
    ("orientation NaN", lambda: vft.orientation_angle([NAN, 0, 0]), "leader_position"),
    ("vft radius <= 0", lambda: vft.vft_positions(LP, -1.0, [0, 1]), "radius_m"),
    ("vft angles NaN", lambda: vft.vft_positions(LP, 20.0, [0, NAN]), "angles_rad"),
    ("vft angles 2-D", lambda: vft.vft_positions(LP, 20.0, np.zeros((2, 2))), "angles_rad"),
    ("vft theta0 NaN", lambda: vft.vft_positions(LP, 20.0, [0, 1], NAN), "theta0_rad"),
    ("formation_targets time NaN", lambda: vft.formation_targets(NAN, [0, 1, 2, 3, 4], LP, LV, 20.0), "time_s"),
    ("transition dt NaN", lambda: ob.transition_matrix(NAN), "dt_s"),
    ("transition dt < 0", lambda: ob.transition_matrix(-1.0), "dt_s"),
    ("predict state shape", lambda: ob.predict(np.zeros(5), np.eye(6), 1.0), "state"),
    ("predict cov shape", lambda: ob.predict(np.zeros(6), np.eye(5), 1.0), "covariance"),
    ("predict NaN", lambda: ob.predict(np.full(6, NAN), np.eye(6), 1.0), "state"),
    ("predict accel < 0", lambda: ob.predict(np.zeros(6), np.eye(6), 1.0, -1.0), "accel_var"),
    ("crlb 3 UAVs", lambda: fc.crlb(S_TRUE, SD_TRUE, U[:3], UD[:3], RV[:3], RV[:3]), "at least 4"),
    ("crlb NaN sensor", lambda: fc.crlb(S_TRUE, SD_TRUE, np.where(np.eye(5, 3) > 0, NAN, U), UD, RV, RV),
     "sensor_pos"),
    ("crlb zero variance", lambda: fc.crlb(S_TRUE, SD_TRUE, U, UD, np.zeros(5), RV), "range_var"),
    ("crlb vel shape", lambda: fc.crlb(S_TRUE, SD_TRUE, U, UD[:4], RV, RV), "sensor_vel"),
    ("crlb_absolute 2 UAVs", lambda: fc.crlb_absolute(S_TRUE, SD_TRUE, U[:2], UD[:2], RV[:2], RV[:2]), "at least 3"),
    ("predicted_eps_p dt NaN", lambda: fc.predicted_eps_p(np.r_[S_TRUE, SD_TRUE], NAN, U, UD, RV, RV), "dt_s"),
    ("twls 4 UAVs", lambda: twls.twls_arrays(U[:4], UD[:4], np.zeros(3), np.zeros(3), RV[:4], RV[:4]), "at least 5"),
    ("twls NaN diff", lambda: twls.twls_arrays(U, UD, np.full(4, NAN), np.zeros(4), RV, RV), "range_diff"),
    ("twls inf var", lambda: twls.twls_arrays(U, UD, np.zeros(4), np.zeros(4), RV, np.full(5, np.inf)), "rate_var"),
    ("twls zero var", lambda: twls.twls_arrays(U, UD, np.zeros(4), np.zeros(4), np.zeros(5), RV), "range_var"),
    ("twls prior shape", lambda: twls.twls_arrays(U, UD, np.ones(4), np.zeros(4), RV, RV, np.zeros(2)),
     "prior_position"),
    ("ml_fix 3 UAVs", lambda: twls.ml_fix(U[:3], UD[:3], np.zeros(2), np.zeros(2), RV[:3], RV[:3],
                                          np.r_[S_TRUE, SD_TRUE]), "at least 4"),
    ("fuse empty", lambda: twls.fuse_reports([]), "empty"),
    ("fuse model", lambda: twls.fuse_reports(reports(U, UD, S_TRUE, SD_TRUE, 20.0, np.random.default_rng(0)),
                                             model="bistatic"), "model"),
    ("fuse absolute method", lambda: twls.fuse_reports(reports(U, UD, S_TRUE, SD_TRUE, 20.0, np.random.default_rng(0)),
                                                       model="absolute", method="twls"), "method"),
    ("sensor cov shape", lambda: ab.sensor_cov_array(np.zeros((5, 2, 2)), 5), "sensor_pos_cov"),
    ("sensor cov NaN", lambda: ab.sensor_cov_array(NAN, 5), "sensor_pos_cov"),
    ("sensor cov < 0", lambda: ab.sensor_cov_array(-1.0, 5), "sensor_pos_cov"),
    ("sensor cov not PSD", lambda: ab.sensor_cov_array(np.tile(-np.eye(3), (5, 1, 1)), 5), "sensor_pos_cov"),
    ("sensor cov asymmetric", lambda: ab.sensor_cov_array(np.tile(np.triu(np.ones((3, 3))), (5, 1, 1)), 5),
     "sensor_pos_cov"),
]


@pytest.mark.parametrize("name,call,match", BAD, ids=[b[0] for b in BAD])
def test_bad_input_raises_naming_the_problem(name, call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_vfeo_bad_inputs():
    prob, cur = _problem()
    with pytest.raises(ValueError, match="start_angles"):
        vfeo.solve_fast(prob, np.zeros(3))
    with pytest.raises(ValueError, match="start_positions"):
        vfeo.solve_paper(prob, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="start_positions"):
        vfeo.solve_paper(prob, np.full((5, 3), NAN))
    with pytest.raises(ValueError, match="mu"):
        vfeo.solve_paper(prob, cur, mu=-1.0)
    with pytest.raises(ValueError, match="positions"):
        vfeo.constraint_values(prob, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="at least 4"):
        vfeo.VfeoProblem(obstacle_pos=S_TRUE, obstacle_vel=SD_TRUE, leader_pos=LP, leader_vel=LV,
                         current_pos=cur[:3], range_var=RV[:3], rate_var=RV[:3])
    with pytest.raises(ValueError, match="range_var"):
        vfeo.VfeoProblem(obstacle_pos=S_TRUE, obstacle_vel=SD_TRUE, leader_pos=LP, leader_vel=LV,
                         current_pos=cur, range_var=np.zeros(5), rate_var=RV)
    ft = vft.formation_targets(0.0, [0, 1, 2, 3, 4], LP, LV, 20.0)
    est = ObstacleEstimate(time_s=0.0, position_enu_m=S_TRUE, velocity_enu_mps=SD_TRUE, covariance=np.eye(6))
    with pytest.raises(ValueError, match="current_positions"):
        vfeo.plan_formation(est, ft, cur[:4], range_var=RV, rate_var=RV)


def test_documented_inf_bounds_not_garbage():
    # fewer than 4 UAVs: the planner's documented fail-safe reading is inf
    assert np.isinf(fc.predicted_eps_p(np.r_[S_TRUE, SD_TRUE], 1.0, U[:3], UD[:3], RV[:3], RV[:3]))
    # collinear sensors: rank loss -> inf diagonal, not finite garbage
    uc = np.array([[0.0, 0, 100], [10, 0, 100], [20, 0, 100], [30, 0, 100], [40, 0, 100]])
    c = fc.crlb(S_TRUE, SD_TRUE, uc, UD, RV, RV)
    assert np.all(np.isinf(np.diag(c))) or np.all(np.isfinite(c)) and fc.eps_p(c) > 1.0
    c2, cond = ab.inverse_or_inf(np.zeros((6, 6)))
    assert np.all(np.isinf(np.diag(c2))) and not np.isfinite(cond)
    # 3 reports: unobservable for the difference model, a fix for the absolute one
    reps = reports(U[:3], UD[:3], S_TRUE, SD_TRUE, 20.0, np.random.default_rng(0))
    est, _ = twls.fuse_reports(reps)
    assert est.status == "unobservable" and np.all(np.isinf(np.diag(est.covariance)))
    est, _ = twls.fuse_reports(reps[:2], model="absolute")
    assert est.status == "unobservable"
