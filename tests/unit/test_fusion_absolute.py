"""Absolute (monostatic) fusion model: exact without noise, unbiased, at the CRLB, covariance = empirical."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import absolute as ab
from companion.fusion import formation_crlb as fc
from companion.fusion.sensing import per_uav_variances
from companion.fusion.twls import fuse_reports
from tests.unit.fusion_cases import S_TRUE, SD_TRUE, consistent_prior, formation, reports

N_TRIALS = 500


@pytest.mark.parametrize("flatness", [0.0, 0.1, 0.4])
def test_noise_free_fix_is_exact(flatness):
    u, ud = formation(flatness)
    rng = np.random.default_rng(1)
    reps = reports(u, ud, S_TRUE, SD_TRUE, 150.0, rng)     # 150 dB: noise ~1e-9 m
    est, diag = fuse_reports(reps, consistent_prior(S_TRUE, SD_TRUE, rng), model="absolute")
    assert diag.model == "absolute" and est.method == "absolute"
    np.testing.assert_allclose(est.position_enu_m, S_TRUE, atol=1e-5)
    np.testing.assert_allclose(est.velocity_enu_mps, SD_TRUE, atol=1e-5)


def test_covariance_is_crlb_absolute():
    u, ud = formation(0.0)
    rv, vv = per_uav_variances(20.0)
    c, _ = ab.absolute_fix_covariance(np.concatenate([S_TRUE, SD_TRUE]), u, ud, np.full(5, rv), np.full(5, vv))
    ref = fc.crlb_absolute(S_TRUE, SD_TRUE, u, ud, np.full(5, rv), np.full(5, vv))
    np.testing.assert_allclose(c, ref, rtol=1e-8, atol=1e-14)
    # the absolute bound is much tighter than the difference model's on a planar formation
    assert fc.eps_p(c) < 0.2 * fc.eps_p(fc.crlb(S_TRUE, SD_TRUE, u, ud, np.full(5, rv), np.full(5, vv)))


@pytest.mark.parametrize("flatness,snr_db", [(0.0, 20.0), (0.1, 0.0), (0.4, -10.0)])
def test_unbiased_and_efficient(flatness, snr_db):
    """500 seeded draws: bias within 4 standard errors per axis; empirical covariance vs the CRLB:
    trace ratio (position, velocity) within [0.85, 1.15] (the 95 % range of a 500-draw trace estimate
    is about +-0.1); the reported covariance equals the CRLB at the truth to 5 %."""
    u, ud = formation(flatness)
    rng = np.random.default_rng(7)
    rv, vv = per_uav_variances(snr_db)
    crlb = fc.crlb_absolute(S_TRUE, SD_TRUE, u, ud, np.full(5, rv), np.full(5, vv))
    errs, covs = [], []
    for _ in range(N_TRIALS):
        est, _ = fuse_reports(reports(u, ud, S_TRUE, SD_TRUE, snr_db, rng),
                              consistent_prior(S_TRUE, SD_TRUE, rng), model="absolute")
        assert est.status == "ok"
        errs.append(est.state - np.concatenate([S_TRUE, SD_TRUE]))
        covs.append(est.covariance)
    e = np.array(errs)
    se = e.std(axis=0, ddof=1) / np.sqrt(N_TRIALS)
    assert np.all(np.abs(e.mean(axis=0)) < 4.0 * se)
    emp = np.cov(e.T)
    for blk in (slice(0, 3), slice(3, 6)):
        ratio = np.trace(emp[blk, blk]) / np.trace(crlb[blk, blk])
        assert 0.85 < ratio < 1.15, ratio
    rep = np.mean(covs, axis=0)
    assert abs(np.trace(rep[:3, :3]) / np.trace(crlb[:3, :3]) - 1.0) < 0.05


def test_sensor_position_covariance_enters_weights_and_covariance():
    u, ud = formation(0.1)
    rng = np.random.default_rng(3)
    reps = reports(u, ud, S_TRUE, SD_TRUE, 20.0, rng)
    prior = consistent_prior(S_TRUE, SD_TRUE, rng)
    for model in ("absolute", "difference"):
        e0, _ = fuse_reports(reps, prior, model=model)
        e1, _ = fuse_reports(reps, prior, model=model, sensor_pos_cov=0.25)
        e2, _ = fuse_reports(reps, prior, model=model, sensor_pos_cov=np.tile(0.25 * np.eye(3), (5, 1, 1)))
        np.testing.assert_allclose(e1.covariance, e2.covariance, rtol=1e-9, atol=1e-12)
        # 0.5 m of navigation error per axis dominates mm-level ranging
        assert fc.eps_p(e1.covariance) > 10.0 * fc.eps_p(e0.covariance)
        z, _ = fuse_reports(reps, prior, model=model, sensor_pos_cov=0.0)
        np.testing.assert_allclose(z.covariance, e0.covariance)


def test_navigation_error_is_covered():
    """500 draws with sensor positions perturbed by N(0, 0.3^2 I): the fix's position NEES with the
    sensor covariance passed has mean within the chi-square(3) 95 % interval for the mean +- 0.25."""
    u, ud = formation(0.0)
    rng = np.random.default_rng(11)
    ne = []
    for _ in range(N_TRIALS):
        reps = reports(u, ud, S_TRUE, SD_TRUE, 20.0, rng)
        noisy = u + rng.normal(0.0, 0.3, u.shape)
        reps = [type(r)(**{**r.__dict__, "sensor_position_enu_m": noisy[k]}) for k, r in enumerate(reps)]
        est, _ = fuse_reports(reps, consistent_prior(S_TRUE, SD_TRUE, rng), model="absolute",
                              sensor_pos_cov=0.09)
        e = est.position_enu_m - S_TRUE
        ne.append(e @ np.linalg.solve(est.covariance[:3, :3], e))
    assert 2.5 < np.mean(ne) < 3.5, np.mean(ne)
