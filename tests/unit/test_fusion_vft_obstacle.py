"""VFTs (eq. 10-12) and obstacle dynamics (eq. 17-18)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import obstacle, vft
from companion.records import ObstacleEstimate


def test_vft_on_circle_at_leader_altitude():
    lp = np.array([-30.0, 40.0, 120.0])
    t = vft.vft_positions(lp, 20.0, vft.uniform_angles(5), vft.orientation_angle(lp))
    np.testing.assert_allclose(np.linalg.norm(t - lp, axis=1), 20.0)
    np.testing.assert_allclose(t[:, 2], 120.0)
    # UAV 0 sits along the quadrant-safe arctan2(y_l, x_l) (second quadrant here)
    d = t[0] - lp
    assert np.arctan2(d[1], d[0]) == pytest.approx(np.arctan2(40.0, -30.0))
    np.testing.assert_allclose(np.diff(vft.uniform_angles(5)), 2 * np.pi / 5)


def test_heading_orientation_and_record():
    lp = np.array([0.0, 0.0, 50.0])
    lv = np.array([0.0, 15.0, 0.0])            # flying north
    rec = vft.formation_targets(2.0, [3, 1, 4], lp, lv, 20.0, orientation="heading")
    np.testing.assert_allclose(rec.target_of(3), [0.0, 20.0, 50.0], atol=1e-12)
    assert rec.reason == "uniform" and rec.uav_ids == (3, 1, 4)
    with pytest.raises(ValueError, match="horizontal leader velocity"):
        vft.orientation_angle(lp, np.zeros(3), "heading")
    with pytest.raises(ValueError, match="orientation"):
        vft.orientation_angle(lp, lv, "sideways")
    with pytest.raises(ValueError, match="radius_m"):
        vft.vft_positions(lp, -1.0, [0.0])


def test_obstacle_model_matrices_and_prediction(rng):
    dt = 0.5
    phi = obstacle.transition_matrix(dt)
    gam = obstacle.noise_gain(dt)
    o = np.array([1.0, 2.0, 3.0, -1.0, 0.5, 2.0])
    np.testing.assert_allclose(phi @ o, [0.5, 2.25, 4.0, -1.0, 0.5, 2.0])
    np.testing.assert_allclose(gam[:3], 0.125 * np.eye(3))
    np.testing.assert_allclose(gam[3:], 0.5 * np.eye(3))
    p0 = np.diag([1.0, 1, 1, 0.1, 0.1, 0.1])
    m, c = obstacle.predict(o, p0, dt, 2.0)
    np.testing.assert_allclose(c, phi @ p0 @ phi.T + 2.0 * gam @ gam.T)
    # Monte Carlo of eq. (17) agrees with the propagated covariance
    n = 20000
    x = rng.multivariate_normal(o, p0, size=n) @ phi.T + rng.normal(size=(n, 3)) * np.sqrt(2.0) @ gam.T
    np.testing.assert_allclose(np.cov(x.T), c, atol=0.05)
    est = ObstacleEstimate(time_s=1.0, position_enu_m=o[:3], velocity_enu_mps=o[3:], covariance=p0)
    pe = obstacle.predict_estimate(est, 1.5, 2.0)
    assert pe.status == "predicted"
    np.testing.assert_allclose(pe.state, m)
    with pytest.raises(ValueError, match="before"):
        obstacle.predict_estimate(est, 0.5)
    with pytest.raises(ValueError, match="dt_s"):
        obstacle.transition_matrix(np.nan)
    with pytest.raises(ValueError, match="positive semi-definite"):
        obstacle.accel_covariance(-np.eye(3))
