"""Mission guidance: closest approach, collision-cone deflection, N-HSF step (never closes on the obstacle)."""

import numpy as np
import pytest

from companion.guidance.nhsf import closest_approach, cone_edge, nhsf_step


def test_closest_approach_hand_computed():
    # passes the origin at 3 m lateral offset after 2 s, horizon 5 s
    d, tau = closest_approach(np.array([[-10.0, 3.0, 0.0]]), np.array([[5.0, 0.0, 0.0]]), 5.0)
    assert d[0] == pytest.approx(3.0) and tau[0] == pytest.approx(2.0)
    # horizon too short: closest at the end of the horizon
    d, tau = closest_approach(np.array([[-10.0, 3.0, 0.0]]), np.array([[5.0, 0.0, 0.0]]), 1.0)
    assert d[0] == pytest.approx(np.hypot(5.0, 3.0)) and tau[0] == pytest.approx(1.0)


def test_cone_edge_grazes_the_sphere_with_the_smallest_change(rng):
    for _ in range(200):
        r = rng.uniform(6.0, 50.0)
        d = rng.normal(size=3)
        d *= r / np.linalg.norm(d)
        w = -d / r * rng.uniform(1.0, 30.0) + rng.normal(scale=0.5, size=3)   # roughly at the obstacle
        w2 = cone_edge(d[None], w[None], 5.0)[0]
        miss, _ = closest_approach(d[None], w2[None], 1e6)
        assert miss[0] >= 5.0 - 1e-6
        # projection: the change is orthogonal to the result and no longer than the original
        assert abs(np.dot(w - w2, w2)) <= 1e-9 * max(np.dot(w, w), 1.0)
        assert np.linalg.norm(w2) <= np.linalg.norm(w) + 1e-12


def test_nhsf_step_never_closes_and_pushes_out(rng):
    s = np.zeros(3)
    for proj in ("toward", "paper"):
        for _ in range(100):
            u = rng.normal(size=(4, 3)) * rng.uniform(1.0, 8.0)
            sd = rng.normal(size=3) * 5.0
            v3 = rng.normal(size=(4, 3)) * 20.0
            res = nhsf_step(v3, np.zeros((4, 3)), u, s, sd, safety_radius_m=5.0, gain_per_s=1.0, dt_s=1.0,
                            projection=proj)
            r_hat = u / np.linalg.norm(u, axis=1, keepdims=True)
            rel_radial = np.einsum("pi,pi->p", r_hat, res.velocity_enu_mps - sd)
            trig = res.triggered
            inside = np.linalg.norm(u, axis=1) < 5.0
            # inside r_s: the range opens (eq. 61 push, closing component removed)
            assert np.all(trig[inside]) and np.all(rel_radial[inside] > 0.0)
            out = trig & ~inside
            if proj == "paper":   # full projection: the range never closes
                assert np.all(rel_radial[out] >= -1e-9)
            else:                 # cone edge: the coming cycle's relative path stays outside r_s
                miss, _ = closest_approach(u[out] - s, res.velocity_enu_mps[out] - sd, 1.0)
                assert np.all(miss >= 5.0 - 1e-6)
            np.testing.assert_allclose(res.velocity_enu_mps[~trig], v3[~trig])


def test_nhsf_step_paper_trigger_ignores_fast_crossings():
    # 20 m away, flying 40 m/s straight through the obstacle: only the predictive trigger reacts
    u = np.array([[-20.0, 0.0, 0.0]])
    v = np.array([[40.0, 0.0, 0.0]])
    pred = nhsf_step(v, np.zeros((1, 3)), u, np.zeros(3), np.zeros(3), safety_radius_m=5.0, gain_per_s=1.0,
                     dt_s=1.0, trigger="predictive")
    lit = nhsf_step(v, np.zeros((1, 3)), u, np.zeros(3), np.zeros(3), safety_radius_m=5.0, gain_per_s=1.0,
                    dt_s=1.0, trigger="paper")
    assert pred.triggered[0] and not lit.triggered[0]
    miss, _ = closest_approach(u, pred.velocity_enu_mps, 1.0)
    assert miss[0] >= 5.0 - 1e-9


def test_bad_options_raise():
    with pytest.raises(ValueError, match="projection"):
        nhsf_step(np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 3)), np.zeros(3), np.zeros(3),
                  safety_radius_m=5.0, gain_per_s=1.0, dt_s=1.0, projection="sideways")


def test_deconflict_keeps_r_min_between_uavs(rng):
    from companion.guidance.nhsf import deconflict

    for _ in range(50):
        u = np.array([[0.0, 0.0, 0.0], [30.0, rng.uniform(-2, 2), rng.uniform(-1, 1)]])
        v = np.array([[15.0, 0.0, 0.0], [-15.0, 0.0, 0.0]])       # head-on, closing at 30 m/s
        v2, inv = deconflict(v, u, r_min_m=5.0, horizon_s=2.0)
        d, _ = closest_approach((u[0] - u[1])[None], (v2[0] - v2[1])[None], 2.0)
        assert inv.all() and d[0] >= 5.0 - 1e-6
        # the change is shared: the mean velocity is unchanged
        np.testing.assert_allclose(v2.mean(axis=0), v.mean(axis=0), atol=1e-12)
    # far apart: untouched
    v3, inv = deconflict(v, np.array([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0]]), r_min_m=5.0, horizon_s=2.0)
    np.testing.assert_array_equal(v3, v)
    assert not inv.any()
