"""Formation CRLB (eq. 48-57): analytic Jacobian vs finite differences, CRLB vs an independent FIM."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import formation_crlb as fc
from companion.fusion.obstacle import transition_matrix


def _scene(rng, p=6, planar=False):
    u = rng.normal(size=(p, 3)) * 20.0
    if planar:
        u[:, 2] = 100.0
    ud = np.tile([20.0, 5.0, 0.0], (p, 1)) + (0 if planar else rng.normal(size=(p, 3)))
    s = np.array([120.0, -40.0, 160.0]) + rng.normal(size=3)
    sd = np.array([-3.0, 3.0, 1.0]) + rng.normal(size=3)
    rv = rng.uniform(1e-5, 4e-5, p)
    vv = rng.uniform(1e-5, 4e-5, p)
    return u, ud, s, sd, rv, vv


def _fd_jacobian(fun, x, h):
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h[k]
        cols.append((fun(x + e) - fun(x - e)) / (2.0 * h[k]))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("planar", [False, True])
def test_jacobian_matches_finite_differences(rng, planar):
    u, ud, s, sd, _, _ = _scene(rng, planar=planar)
    x = np.concatenate([s, sd])
    D = fc.jacobian(s, sd, u, ud)
    Dn = _fd_jacobian(lambda z: fc.measurement_model(z[:3], z[3:], u, ud), x, np.full(6, 1e-4))
    assert D.shape == (10, 6)
    np.testing.assert_allclose(D, Dn, rtol=1e-6, atol=1e-6 * np.abs(D).max())


def test_trace_gradient_matches_finite_differences(rng):
    u, ud, s, sd, rv, vv = _scene(rng)
    f, g = fc.trace_crlb_p_and_grad(s, sd, u, ud, rv, vv)
    fun = lambda z: fc.trace_crlb_p_and_grad(s, sd, z.reshape(-1, 3), ud, rv, vv)[0]  # noqa: E731
    gn = _fd_jacobian(fun, u.ravel(), np.full(u.size, 1e-4)).reshape(u.shape)
    np.testing.assert_allclose(g, gn, rtol=1e-6, atol=1e-6 * np.abs(g).max())
    np.testing.assert_allclose(f, np.trace(fc.crlb(s, sd, u, ud, rv, vv)[:3, :3]), rtol=1e-10)


def test_crlb_equals_inverse_of_independent_fim(rng):
    """FIM from the absolute-measurement model: differencing matrix T, per-UAV diagonal
    covariance, numerical Jacobian of [r_i; rdot_i] - no eq. (51)-(55) involved."""
    p = 5
    u, ud, s, sd, rv, vv = _scene(rng, p=p)
    x = np.concatenate([s, sd])

    def absolute(z):
        r, rd = fc.ranges_and_rates(z[:3], z[3:], u, ud)
        return np.concatenate([r, rd])

    J = _fd_jacobian(absolute, x, np.full(6, 1e-4))
    T1 = np.hstack([-np.ones((p - 1, 1)), np.eye(p - 1)])
    T = np.block([[T1, np.zeros_like(T1)], [np.zeros_like(T1), T1]])
    sigma = np.diag(np.concatenate([rv, vv]))
    Jd = T @ J
    fim_ind = Jd.T @ np.linalg.inv(T @ sigma @ T.T) @ Jd
    c = fc.crlb(s, sd, u, ud, rv, vv)
    np.testing.assert_allclose(c, np.linalg.inv(fim_ind), rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(fc.q_matrix(rv, vv), T @ sigma @ T.T, rtol=1e-12)
    assert fc.eps_p(c) == pytest.approx(np.sqrt(np.trace(c[:3, :3])))
    assert fc.eps_v(c) == pytest.approx(np.sqrt(np.trace(c[3:, 3:])))


def test_q_inverse_closed_form_and_batch(rng):
    rv = rng.uniform(1e-6, 1e-4, size=(4, 7))
    vv = rng.uniform(1e-6, 1e-4, size=(4, 7))
    q = fc.q_matrix(rv, vv)
    np.testing.assert_allclose(fc.q_inverse(rv, vv) @ q, np.broadcast_to(np.eye(12), (4, 12, 12)),
                               atol=1e-8)
    u, ud, s, sd, _, _ = _scene(rng, p=7)
    cb = fc.crlb(np.broadcast_to(s, (4, 3)), np.broadcast_to(sd, (4, 3)),
                 np.broadcast_to(u, (4, 7, 3)), np.broadcast_to(ud, (4, 7, 3)), rv, vv)
    for i in range(4):
        np.testing.assert_allclose(cb[i], fc.crlb(s, sd, u, ud, rv[i], vv[i]), rtol=1e-10)


def test_predicted_eps_p_uses_obstacle_model(rng):
    u, ud, s, sd, rv, vv = _scene(rng)
    o = np.concatenate([s, sd])
    on = transition_matrix(0.7) @ o
    want = fc.eps_p(fc.crlb(on[:3], on[3:], u, ud, rv, vv))
    assert fc.predicted_eps_p(o, 0.7, u, ud, rv, vv) == pytest.approx(float(want), rel=1e-12)


def test_singular_geometry_gives_inf_not_raise():
    u = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0], [40, 0, 0]])   # collinear
    ud = np.zeros((5, 3))
    c = fc.crlb(np.array([5.0, 50.0, 0.0]), np.zeros(3), u, ud, np.full(5, 1e-4), np.full(5, 1e-4))
    assert not np.isfinite(fc.eps_p(c))
    assert fc.normalized_condition(fc.fim(np.array([5.0, 50.0, 0.0]), np.zeros(3), u, ud,
                                          np.full(5, 1e-4), np.full(5, 1e-4))) > 1e10


def test_absolute_measurement_bound_is_tighter(rng):
    u, ud, s, sd, rv, vv = _scene(rng, p=5, planar=True)
    x = np.concatenate([s, sd])

    def absolute(z):
        r, rd = fc.ranges_and_rates(z[:3], z[3:], u, ud)
        return np.concatenate([r, rd])

    J = _fd_jacobian(absolute, x, np.full(6, 1e-4))
    want = np.linalg.inv(J.T @ np.diag(1.0 / np.concatenate([rv, vv])) @ J)
    ca = fc.crlb_absolute(s, sd, u, ud, rv, vv)
    np.testing.assert_allclose(ca, want, rtol=1e-5, atol=1e-14)
    assert fc.eps_p(ca) < fc.eps_p(fc.crlb(s, sd, u, ud, rv, vv))
