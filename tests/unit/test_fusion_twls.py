"""TWLS fusion (eq. 40-47): exactness, planar mode, mirror sign, statistics vs CRLB, ML fallback, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import formation_crlb as fc
from companion.fusion import twls, vft
from companion.records import ObstacleEstimate, RangeDopplerReport

RV = 7.0e-6    # ~ (2.7 mm)^2, the 20 dB sensing CRLB
VV = 7.4e-6


def _formation(rng, p=5, planar=True):
    lp = np.array([10.0, -20.0, 100.0])
    lv = np.array([20.0, 5.0, 0.0])
    u = vft.vft_positions(lp, 20.0, vft.uniform_angles(p) + rng.uniform(0, 2 * np.pi))
    if not planar:
        u[:, 2] += np.array([8.0, -8.0, 6.0, -6.0, 0.0, 3.0, -3.0, 5.0][:p] if p <= 8 else rng.uniform(-8, 8, p))
    return u, np.tile(lv, (p, 1))


def _measure(rng, s, sd, u, ud, scale=0.0):
    r, rd = fc.ranges_and_rates(s, sd, u, ud)
    r = r + scale * rng.normal(size=r.shape) * np.sqrt(RV)
    rd = rd + scale * rng.normal(size=rd.shape) * np.sqrt(VV)
    return r, rd


def _reports(u, ud, r, rd, ids=None):
    ids = range(len(r)) if ids is None else ids
    return [RangeDopplerReport(uav_id=i, time_s=3.0, range_m=r[k], range_rate_mps=rd[k], range_var_m2=RV,
                               range_rate_var_m2ps2=VV, snr_db=20.0, sensor_position_enu_m=u[k],
                               sensor_velocity_enu_mps=ud[k]) for k, i in enumerate(ids)]


def _prior(s, sd):
    return ObstacleEstimate(time_s=3.0, position_enu_m=s + 1.0, velocity_enu_mps=sd - 0.5,
                            covariance=np.eye(6), status="predicted")


S = np.array([90.0, 60.0, 150.0])
SD = np.array([-3.0, 3.0, 1.0])


@pytest.mark.parametrize("planar", [True, False])
def test_noise_free_is_exact(rng, planar):
    u, ud = _formation(rng, 6, planar)
    r, rd = _measure(rng, S, SD, u, ud)
    out = twls.twls_arrays(u, ud, r[1:] - r[0], rd[1:] - rd[0], np.full(6, RV), np.full(6, VV), S[None])
    assert bool(out.planar[0]) == planar
    np.testing.assert_allclose(out.position[0], S, atol=1e-6)
    np.testing.assert_allclose(out.velocity[0], SD, atol=1e-6)


def test_planar_mirror_sign_follows_prior(rng):
    u, ud = _formation(rng, 5, planar=True)
    mirror = S.copy()
    mirror[2] = 2 * 100.0 - S[2]       # reflection in the formation plane z = 100
    r, rd = _measure(rng, S, SD, u, ud)
    args = (u, ud, r[1:] - r[0], rd[1:] - rd[0], np.full(5, RV), np.full(5, VV))
    up = twls.twls_arrays(*args, S[None])
    down = twls.twls_arrays(*args, mirror[None])
    np.testing.assert_allclose(up.position[0], S, atol=1e-6)
    np.testing.assert_allclose(down.position[0], mirror, atol=1e-6)
    none = twls.twls_arrays(*args, None)
    assert bool(none.mirror_ambiguous[0])


@pytest.mark.parametrize("planar", [True, False])
def test_statistics_unbiased_and_near_crlb(rng, planar):
    """4000 noise draws at the 20 dB sigma: bias < 4 standard errors per component and the
    RMSE within 10 % of sqrt(tr CRLB_P) (the bound; sampling spread of the RMSE is ~1.5 %)."""
    n = 4000
    u, ud = _formation(rng, 5, planar)
    r, rd = _measure(rng, np.broadcast_to(S, (n, 3)), np.broadcast_to(SD, (n, 3)),
                     np.broadcast_to(u, (n, 5, 3)), np.broadcast_to(ud, (n, 5, 3)), scale=1.0)
    out = twls.twls_arrays(np.broadcast_to(u, (n, 5, 3)), np.broadcast_to(ud, (n, 5, 3)),
                           r[:, 1:] - r[:, :1], rd[:, 1:] - rd[:, :1], np.full((n, 5), RV),
                           np.full((n, 5), VV), np.broadcast_to(S, (n, 3)))
    c = fc.crlb(S, SD, u, ud, np.full(5, RV), np.full(5, VV))
    err_p = out.position - S
    err_v = out.velocity - SD
    se_p = np.sqrt(np.diag(c)[:3] / n)
    se_v = np.sqrt(np.diag(c)[3:] / n)
    assert np.all(np.abs(err_p.mean(0)) < 4 * se_p)
    assert np.all(np.abs(err_v.mean(0)) < 4 * se_v)
    ratio_p = np.sqrt(np.mean(np.sum(err_p**2, 1))) / fc.eps_p(c)
    ratio_v = np.sqrt(np.mean(np.sum(err_v**2, 1))) / fc.eps_v(c)
    assert 0.93 < ratio_p < 1.10
    assert 0.93 < ratio_v < 1.10


def test_quick_statistics_near_crlb(rng):
    """Fast tier: 600 planar draws, RMSE within 15 % of the bound."""
    n = 600
    u, ud = _formation(rng, 5, True)
    r, rd = _measure(rng, np.broadcast_to(S, (n, 3)), np.broadcast_to(SD, (n, 3)),
                     np.broadcast_to(u, (n, 5, 3)), np.broadcast_to(ud, (n, 5, 3)), scale=1.0)
    out = twls.twls_arrays(np.broadcast_to(u, (n, 5, 3)), np.broadcast_to(ud, (n, 5, 3)),
                           r[:, 1:] - r[:, :1], rd[:, 1:] - rd[:, :1], np.full((n, 5), RV),
                           np.full((n, 5), VV), np.broadcast_to(S, (n, 3)))
    c = fc.crlb(S, SD, u, ud, np.full(5, RV), np.full(5, VV))
    ratio = np.sqrt(np.mean(np.sum((out.position - S) ** 2, 1))) / fc.eps_p(c)
    assert 0.85 < ratio < 1.15


def test_fuse_reports_methods_by_formation_size(rng):
    for p, method, status in ((7, "twls-planar", "ok"), (5, "twls-planar", "ok"), (4, "ml", "ok"),
                              (3, "none", "unobservable")):
        u, ud = _formation(rng, p, True)
        r, rd = _measure(rng, S, SD, u, ud, scale=1.0)
        est, diag = twls.fuse_reports(_reports(u, ud, r, rd), _prior(S, SD))
        assert (diag.method, est.status) == (method, status), diag.reason
        assert est.n_sensors == p
        if status == "ok":
            assert np.linalg.norm(est.position_enu_m - S) < 6 * diag.eps_p_m
            assert est.covariance.shape == (6, 6)
    u, ud = _formation(rng, 4, True)
    r, rd = _measure(rng, S, SD, u, ud, scale=1.0)
    est, diag = twls.fuse_reports(_reports(u, ud, r, rd), None)
    assert est.status == "unobservable"


def test_fuse_reports_reference_reordering(rng):
    u, ud = _formation(rng, 6, False)
    r, rd = _measure(rng, S, SD, u, ud)
    reps = _reports(u, ud, r, rd, ids=[10, 11, 12, 13, 14, 15])
    est, diag = twls.fuse_reports(reps[::-1], _prior(S, SD), reference_id=12)
    assert diag.method == "twls-full"
    np.testing.assert_allclose(est.position_enu_m, S, atol=1e-6)


def test_ml_fix_p4_noise_free(rng):
    u, ud = _formation(rng, 4, True)
    r, rd = _measure(rng, S, SD, u, ud)
    x0 = np.concatenate([S + [3.0, -2.0, 2.0], SD + 0.5])
    x, it, ok, cost = twls.ml_fix(u, ud, r[1:] - r[0], rd[1:] - rd[0], np.full(4, RV), np.full(4, VV), x0)
    assert ok and cost < 1e-10
    np.testing.assert_allclose(x, np.concatenate([S, SD]), atol=1e-5)


def test_degenerate_geometry_reported_not_raised(rng):
    u, ud = _formation(rng, 5, True)
    s_in_plane = np.array([90.0, 60.0, 100.2])     # 0.1 deg above the formation plane
    r, rd = _measure(rng, s_in_plane, SD, u, ud, scale=1.0)
    est, diag = twls.fuse_reports(_reports(u, ud, r, rd), _prior(s_in_plane, SD))
    assert est.status == "degenerate"
    assert diag.reason
    assert np.all(np.isfinite(est.position_enu_m))
    # collinear sensors: rank loss, still no exception
    uc = np.array([[0.0, 0, 100], [10, 0, 100], [20, 0, 100], [30, 0, 100], [40, 0, 100]])
    r, rd = _measure(rng, S, SD, uc, ud)
    est, diag = twls.fuse_reports(_reports(uc, ud, r, rd), _prior(S, SD))
    assert est.status == "degenerate"


def test_bad_input_raises_naming_the_problem(rng):
    u, ud = _formation(rng, 5, True)
    r, rd = _measure(rng, S, SD, u, ud)
    args = [u, ud, r[1:] - r[0], rd[1:] - rd[0], np.full(5, RV), np.full(5, VV)]
    bad = list(args)
    bad[2] = np.ones(3)
    with pytest.raises(ValueError, match="range_diff must have shape"):
        twls.twls_arrays(*bad)
    bad = list(args)
    bad[0] = u[:, :2]
    with pytest.raises(ValueError, match="sensor_pos must have shape"):
        twls.twls_arrays(*bad)
    bad = list(args)
    bad[3] = bad[3].copy()
    bad[3][1] = np.nan
    with pytest.raises(ValueError, match="rate_diff contains NaN"):
        twls.twls_arrays(*bad)
    bad = list(args)
    bad[0] = u.copy()
    bad[0][3] = bad[0][1]
    with pytest.raises(ValueError, match="duplicate UAV positions"):
        twls.twls_arrays(*bad)
    bad = list(args)
    bad[4] = np.full(5, -1.0)
    with pytest.raises(ValueError, match="range_var must be > 0"):
        twls.twls_arrays(*bad)
    with pytest.raises(ValueError, match="at least 5 UAVs"):
        twls.twls_arrays(u[:4], ud[:4], r[1:4] - r[0], rd[1:4] - rd[0], np.full(4, RV), np.full(4, VV))
    reps = _reports(u, ud, r, rd)
    with pytest.raises(ValueError, match="needs at least 5 UAVs"):
        twls.fuse_reports(reps[:4], _prior(S, SD), method="twls")
    with pytest.raises(ValueError, match="needs at least 4 UAVs"):
        twls.fuse_reports(reps[:3], _prior(S, SD), method="ml")
    with pytest.raises(ValueError, match="needs a prior"):
        twls.fuse_reports(reps, None, method="ml")
    with pytest.raises(ValueError, match="duplicate uav_id"):
        twls.fuse_reports(reps + reps[:1])
    with pytest.raises(ValueError, match="reference_id"):
        twls.fuse_reports(reps, reference_id=99)
    dup = _reports(np.vstack([u[:4], u[1:2]]), ud, r, rd)
    with pytest.raises(ValueError, match="duplicate UAV positions"):
        twls.fuse_reports(dup, _prior(S, SD))
    with pytest.raises(ValueError, match="initial_state"):
        twls.ml_fix(u, ud, r[1:] - r[0], rd[1:] - rd[0], np.full(5, RV), np.full(5, VV), np.full(6, np.nan))


@pytest.mark.parametrize("kind", ["planar", "non-planar", "near-planar"])
def test_single_path_matches_batched(rng, kind):
    u, ud = _formation(rng, 6, kind == "planar")
    if kind == "near-planar":
        u, ud = _formation(rng, 6, True)
        u[:, 2] += rng.uniform(-1.0, 1.0, 6)
    r, rd = _measure(rng, S, SD, u, ud, scale=3.0)
    args = (u, ud, r[1:] - r[0], rd[1:] - rd[0], np.full(6, RV), np.full(6, VV))
    one = twls.twls_single(*args, S)
    many = twls.twls_arrays(*args, S[None])
    np.testing.assert_allclose(one["position"], many.position[0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(one["velocity"], many.velocity[0], rtol=1e-9, atol=1e-9)
    assert one["planar"] == bool(many.planar[0])


def test_batch_with_a_singular_row_still_solves_the_others(rng):
    u, ud = _formation(rng, 5, False)
    uc = np.array([[0.0, 0, 100], [10, 0, 100], [20, 0, 100], [30, 0, 100], [40, 0, 100]])   # collinear
    U = np.stack([u, uc, u])
    Ud = np.stack([ud, ud, ud])
    r, rd = _measure(rng, np.broadcast_to(S, (3, 3)), np.broadcast_to(SD, (3, 3)), U, Ud)
    with np.errstate(all="ignore"):
        out = twls.twls_arrays(U, Ud, r[:, 1:] - r[:, :1], rd[:, 1:] - rd[:, :1], np.full((3, 5), RV),
                               np.full((3, 5), VV), np.broadcast_to(S, (3, 3)))
    np.testing.assert_allclose(out.position[[0, 2]], np.stack([S, S]), atol=1e-6)


def test_valid_but_poor_input_never_raises(rng):
    """Random poor geometries (far, in-plane, nearly collinear, large noise): a record, never an exception."""
    for k in range(40):
        p = int(rng.integers(4, 9))
        u = rng.normal(size=(p, 3)) * rng.choice([0.5, 20.0, 200.0])
        if k % 4 == 0:
            u[:, 2] = 0.0                                  # coplanar
        if k % 4 == 1:
            u[:, 1:] *= 1e-3                               # nearly collinear
        ud = rng.normal(size=(p, 3)) * rng.choice([0.0, 1.0, 20.0])
        s = rng.normal(size=3) * rng.choice([10.0, 1e3, 1e5])
        if k % 4 == 2:
            s[2] = u[:, 2].mean()                          # obstacle in the plane
        sd = rng.normal(size=3) * 10.0
        r, rd = fc.ranges_and_rates(s, sd, u, ud)
        r = np.abs(r + rng.normal(size=p) * rng.choice([1e-3, 1.0, 100.0]))
        rd = rd + rng.normal(size=p) * rng.choice([1e-3, 1.0, 100.0])
        prior = None if k % 3 == 0 else ObstacleEstimate(time_s=3.0, position_enu_m=s + rng.normal(size=3) * 5,
                                                       velocity_enu_mps=sd, covariance=np.eye(6))
        est, diag = twls.fuse_reports(_reports(u, ud, r, rd), prior)
        assert est.status in ("ok", "degenerate", "unobservable", "ambiguous")
        assert np.all(np.isfinite(est.position_enu_m)) and est.covariance.shape == (6, 6)
        assert diag.n_sensors == p
