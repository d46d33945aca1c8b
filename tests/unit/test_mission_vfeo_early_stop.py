"""vfeo.solve_fast when SLSQP stops early (a result without ``nit``, or a non-finite end point):
no AttributeError, the planned angles are kept when every start fails (the mission runner relies
on it in the paper scenario's chasing phase)."""

import numpy as np
from scipy.optimize import OptimizeResult

from companion.fusion import vfeo, vft


def _problem():
    lp = np.array([100.0, 100.0, 100.0])
    lv = np.array([16.0, 0.0, 0.0])
    ang = vft.uniform_angles(5)
    cur = vft.vft_positions(lp - lv, 20.0, ang)
    return vfeo.VfeoProblem(obstacle_pos=lp + np.array([150.0, 40.0, 20.0]), obstacle_vel=np.array([-3.0, 3.0, 1.0]),
                            leader_pos=lp, leader_vel=lv, current_pos=cur, range_var=np.full(5, 1e-4),
                            rate_var=np.full(5, 1e-4), v_max_mps=78.0), ang


def test_solve_fast_tolerates_results_without_nit(monkeypatch):
    pr, ang = _problem()
    ref = vfeo.solve_fast(pr, ang)
    real = vfeo.minimize

    def no_nit(*a, **kw):       # the same optimum, but the result lacks ``nit`` (early SLSQP exit)
        r = real(*a, **kw)
        return OptimizeResult({k: v for k, v in r.items() if k != "nit"})

    monkeypatch.setattr(vfeo, "minimize", no_nit)
    res = vfeo.solve_fast(pr, ang)
    assert res.iterations == 0
    np.testing.assert_allclose(res.positions, ref.positions, atol=1e-9)
    assert res.eps_p_m == ref.eps_p_m


def test_solve_fast_keeps_the_planned_angles_when_every_start_fails(monkeypatch):
    pr, ang = _problem()

    def broken(fun, x0, *a, **kw):
        return OptimizeResult(x=np.full_like(np.asarray(x0, dtype=float), np.nan), success=False, status=9)

    monkeypatch.setattr(vfeo, "minimize", broken)
    res = vfeo.solve_fast(pr, ang)
    assert np.all(np.isfinite(res.positions))
    # planned angles: the positions stay on the uniform circle (relative spacing 72 deg)
    d = np.diff(np.unwrap(np.sort(np.asarray(res.angles_rad) % (2 * np.pi))))
    np.testing.assert_allclose(d, 2 * np.pi / 5, atol=1e-9)
    assert res.eps_p_m == res.eps_p_initial_m or np.isclose(res.eps_p_m, res.eps_p_initial_m, rtol=1e-6)
