"""VFEO (eq. 58-59): constraints (57a)-(57e) hold, eps_P improves, trigger, penalty gradient."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import vfeo, vft
from companion.records import FormationTargets, ObstacleEstimate

RV = 7.0e-6
VV = 7.4e-6


def _problem(rng, p=5, dist=150.0, elev_deg=30.0, v_max=78.0, obstacle=None):
    lp = np.array([100.0, 100.0, 100.0])
    lv = np.array([20.0, 5.0, 0.0])
    ang = vft.uniform_angles(p) + rng.uniform(0, 2 * np.pi)
    cur = vft.vft_positions(lp - lv, 20.0, ang)
    if obstacle is None:
        az = rng.uniform(0, 2 * np.pi)
        el = np.deg2rad(elev_deg)
        obstacle = lp + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    pr = vfeo.VfeoProblem(obstacle_pos=obstacle, obstacle_vel=np.array([-3.0, 3.0, 1.0]), leader_pos=lp,
                          leader_vel=lv, current_pos=cur, range_var=np.full(p, RV),
                          rate_var=np.full(p, VV), v_max_mps=v_max)
    return pr, ang


def _check_constraints(pr, u, tol=1e-3):
    c = vfeo.constraint_values(pr, u)
    assert np.abs(c["57a"]).max() <= tol
    assert np.abs(c["57b"]).max() <= tol
    for k in ("57c", "57d", "57e"):
        assert c[k].min() >= -tol, k


@pytest.mark.parametrize("p", [5, 7])
def test_fast_meets_constraints_and_improves(rng, p):
    for _ in range(3):
        pr, ang = _problem(rng, p=p)
        res = vfeo.solve_fast(pr, ang)
        _check_constraints(pr, res.positions)
        assert res.max_violation_m <= 1e-3
        assert res.eps_p_m <= res.eps_p_initial_m * (1 + 1e-9)
        assert res.eps_p_m < 0.95 * res.eps_p_initial_m     # reshaping buys accuracy here


def test_fast_active_step_and_obstacle_constraints(rng):
    # tight v_max: (57c) active; obstacle right next to the circle: (57e) active
    lp = np.array([100.0, 100.0, 100.0])
    pr, ang = _problem(rng, p=5, v_max=24.0, obstacle=lp + np.array([22.0, 0.0, 2.0]))
    res = vfeo.solve_fast(pr, ang)
    _check_constraints(pr, res.positions)
    c = vfeo.constraint_values(pr, res.positions)
    assert c["57c"].min() < 5.0       # the step bound shapes the result
    assert res.feasible


def test_paper_descends_and_nearly_meets_constraints(rng):
    pr, ang = _problem(rng, p=5)
    start = pr.positions(ang)
    res = vfeo.solve_paper(pr, start, max_iter=300)
    q0, _ = vfeo.penalty_objective(pr, start, 1e3)
    q1, _ = vfeo.penalty_objective(pr, res.positions, 1e3)
    assert q1 < q0
    assert res.eps_p_m < res.eps_p_initial_m
    assert res.max_violation_m < 0.05     # exterior penalty: approximate feasibility only


def test_penalty_gradient_matches_finite_differences(rng):
    pr, ang = _problem(rng, p=5, obstacle=np.array([120.0, 100.0, 101.0]))
    u = pr.positions(ang) + rng.normal(size=(5, 3)) * 2.0      # violate everything a bit
    _, g = vfeo.penalty_objective(pr, u, 10.0)
    gn = np.zeros_like(u)
    h = 1e-6
    for i in range(5):
        for k in range(3):
            e = np.zeros_like(u)
            e[i, k] = h
            gn[i, k] = (vfeo.penalty_objective(pr, u + e, 10.0)[0] - vfeo.penalty_objective(pr, u - e, 10.0)[0]) / (2 * h)
    np.testing.assert_allclose(g, gn, rtol=1e-5, atol=1e-6 * np.abs(g).max())


def _planned(p, lp, lv):
    return vft.formation_targets(1.0, list(range(p)), lp, lv, 20.0, orientation="heading")


def test_plan_formation_trigger(rng):
    p = 5
    lp = np.array([100.0, 100.0, 100.0])
    lv = np.array([20.0, 5.0, 0.0])
    planned = _planned(p, lp, lv)
    cur = planned.targets_enu_m - lv
    near = ObstacleEstimate(time_s=0.0, position_enu_m=lp + [30.0, 10.0, 20.0], velocity_enu_mps=[0, 0, 0],
                            covariance=np.eye(6))
    out, res, e = vfeo.plan_formation(near, planned, cur, range_var=RV, rate_var=VV, orientation="heading")
    assert res is None and out is planned and e < vfeo.ZETA_M
    far = ObstacleEstimate(time_s=0.0, position_enu_m=lp + [180.0, 80.0, 30.0], velocity_enu_mps=[-3, 3, 1],
                           covariance=np.eye(6))
    out, res, e = vfeo.plan_formation(far, planned, cur, range_var=RV, rate_var=VV, orientation="heading")
    assert e > vfeo.ZETA_M
    assert isinstance(out, FormationTargets) and out.reason == "vfeo-fast"
    assert res.eps_p_m < e
    np.testing.assert_allclose(np.linalg.norm(out.targets_enu_m - lp, axis=1), 20.0, atol=1e-9)
    # the betas reproduce the targets through eq. (10)-(12)
    th0 = vft.orientation_angle(lp, lv, "heading")
    np.testing.assert_allclose(vft.vft_positions(lp, 20.0, out.angles_rad, th0), out.targets_enu_m, atol=1e-9)


def test_vfeo_bad_input():
    lp = np.zeros(3)
    cur = vft.vft_positions(lp, 20.0, vft.uniform_angles(5))
    kw = dict(obstacle_pos=np.array([100.0, 0, 50]), obstacle_vel=np.zeros(3), leader_pos=lp,
              leader_vel=np.array([20.0, 0, 0]), current_pos=cur, range_var=np.full(5, RV),
              rate_var=np.full(5, VV))
    with pytest.raises(ValueError, match="57d infeasible"):
        vfeo.VfeoProblem(**{**kw, "r_min_m": 39.0})
    with pytest.raises(ValueError, match="current_pos"):
        vfeo.VfeoProblem(**{**kw, "current_pos": cur[:, :2]})
    with pytest.raises(ValueError, match="at least 4 UAVs"):
        vfeo.VfeoProblem(**{**kw, "current_pos": cur[:3], "range_var": RV, "rate_var": VV})
    with pytest.raises(ValueError, match="obstacle_pos"):
        vfeo.VfeoProblem(**{**kw, "obstacle_pos": np.array([np.nan, 0, 0])})


def test_fast_objective_gradient_matches_finite_differences(rng):
    pr, ang = _problem(rng, p=6)
    ctx = vfeo._FastContext(pr)
    th = ang + rng.normal(size=6) * 0.2
    f, g = ctx.objective(th)
    gn = np.array([(ctx.objective(th + e)[0] - ctx.objective(th - e)[0]) / 2e-6 for e in np.eye(6) * 1e-6])
    np.testing.assert_allclose(g, gn, rtol=1e-6, atol=1e-7 * np.abs(g).max())
    # and the objective is log tr CRLB_P of the points on the circle
    assert np.exp(f) == pytest.approx(vfeo.eps_p_at(pr, pr.positions(th)) ** 2, rel=1e-10)
