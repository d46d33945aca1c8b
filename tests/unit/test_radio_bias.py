"""Per-UAV radio biases (issue 14 item 4): ``[sensing] range_bias_sigma_m`` / ``rate_bias_sigma_mps``.

The world draws each radio's fixed range and rate bias once per mission (``sitl.scene.radio_biases``)
and synthesises its echoes at the biased range and rate; the companion knows only the stated sigmas
and adds their squares to each report's variances (``companion.pipeline.sense``). Checked through
the very functions the processes and the in-process runner call: the estimate is offset by the
bias, and the absolute-model fix stays consistent (NEES) only with the stated variance added.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.isac.dmrs import DmrsConfig
from companion.pipeline.sense import sense
from companion.fusion.fuse import fuse_reports
from companion.records import UavState
from companion.scenario import load_scenario, validate as validate_scenario
from sitl.scene import ObstacleTruth, formation_echoes, radio_biases
from tests.unit.fusion_cases import S_TRUE, SD_TRUE, consistent_prior, formation, nees

CFG = DmrsConfig.paper_table1()


def _scn(range_sigma=0.0, rate_sigma=0.0, seed=0, model="absolute"):
    s = load_scenario("fixedwing")
    return replace(s, seed=seed, sensing=replace(s.sensing, range_bias_sigma_m=range_sigma,
                                                 rate_bias_sigma_mps=rate_sigma, fusion_model=model,
                                                 snr_model="fixed", snr_db=20.0))


def test_biases_are_zero_by_default_fixed_per_seed_and_have_the_stated_spread():
    rb, vb = radio_biases(_scn())
    assert rb.shape == vb.shape == (5,) and not rb.any() and not vb.any()
    a = radio_biases(_scn(0.05, 0.02, seed=3))
    b = radio_biases(_scn(0.05, 0.02, seed=3))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    draws = np.array([np.concatenate(radio_biases(_scn(0.05, 0.02, seed=s))) for s in range(400)])
    # 2000 draws per sigma: the sample std within 6 % (about 4 standard errors), mean ~ 0
    assert draws[:, :5].std() == pytest.approx(0.05, rel=0.06)
    assert draws[:, 5:].std() == pytest.approx(0.02, rel=0.06)
    assert abs(draws[:, :5].mean()) < 4 * 0.05 / np.sqrt(2000)


def test_invalid_bias_settings_are_refused():
    s = _scn()
    with pytest.raises(ValueError, match="sensing.range_bias_sigma_m"):
        validate_scenario(replace(s, sensing=replace(s.sensing, range_bias_sigma_m=-0.1)))
    with pytest.raises(ValueError, match="sensing.rate_bias_sigma_mps"):
        validate_scenario(replace(s, sensing=replace(s.sensing, rate_bias_sigma_mps=float("nan"))))
    with pytest.raises(ValueError, match="truth-index"):
        validate_scenario(replace(s, sensing=replace(s.sensing, range_bias_sigma_m=0.01, labels="label-free")))


def _well_conditioned():
    """The fusion consistency cases' geometry (tests/unit/fusion_cases.py): 180 m from the formation
    centre, 51 deg over its plane, formation flatness 0.1."""
    u, ud = formation(0.1)
    return u, ud, [ObstacleTruth(0, "s", S_TRUE.copy(), SD_TRUE.copy(), 1.0)]


def _geometry():
    pos = np.array([[0.0, 0.0, 100.0], [20.0, 5.0, 101.5], [-10.0, 18.0, 98.5], [5.0, -19.0, 101.5],
                    [-17.0, -9.0, 98.5]])
    vel = np.tile([25.0, 0.0, 0.0], (5, 1))
    obs = [ObstacleTruth(0, "s", np.array([300.0, 40.0, 100.0]), np.array([-2.0, 1.0, 0.0]), 1.0)]
    return pos, vel, obs


def _reports(scn, pos, vel, obs, rng):
    rb, vb = radio_biases(scn)
    ech = formation_echoes(scn, CFG, pos, vel, obs, rng, rb, vb)
    by_uav = {}
    for i, u in enumerate(scn.uav_ids):
        st = UavState(uav_id=int(u), time_s=0.0, position_enu_m=pos[i], velocity_enu_mps=vel[i])
        by_uav[int(u)] = sense(ech[i][1], ech[i][0], CFG, scn.sensing, st)
    return by_uav, rb, vb


def test_the_echo_carries_the_bias_and_the_report_its_stated_variance():
    scn = _scn(0.05, 0.03, seed=5)
    pos, vel, obs = _geometry()
    d = obs[0].position_enu_m - pos
    r_true = np.linalg.norm(d, axis=1)
    rate_true = np.einsum("pi,pi->p", d, obs[0].velocity_enu_mps - vel) / r_true
    err_r, err_v = [], []
    for n in range(20):
        by_uav, rb, vb = _reports(scn, pos, vel, obs, np.random.default_rng([9, n]))
        reps = [by_uav[int(u)][1][0] for u in scn.uav_ids]
        err_r.append([r.range_m for r in reps] - r_true)
        err_v.append([r.range_rate_mps for r in reps] - rate_true)
    nb = _reports(_scn(seed=5), pos, vel, obs, np.random.default_rng([9, 0]))[0]
    crlb_var = nb[1][1][0].range_var_m2
    # mean over 20 noise draws: the fixed bias, within 4 noise standard errors (noise std ~3 mm at 20 dB)
    sr, sv = np.sqrt(crlb_var), np.sqrt(nb[1][1][0].range_rate_var_m2ps2)
    np.testing.assert_allclose(np.mean(err_r, axis=0), rb, atol=4 * sr / np.sqrt(20) + 1e-4)
    np.testing.assert_allclose(np.mean(err_v, axis=0), vb, atol=4 * sv / np.sqrt(20) + 1e-4)
    assert np.abs(rb).max() > 10 * sr                   # the bias dominates the noise here
    rep = reps[1]
    assert rep.range_var_m2 == pytest.approx(crlb_var + 0.05 ** 2, rel=0.2)   # SNR estimate varies per draw
    assert rep.range_var_m2 > 0.05 ** 2


def _nees(range_sigma, rate_sigma, inflate: bool, n=150, geometry=None):
    """Position NEES of the absolute-model fixes (``fuse_reports`` with a consistent 2 m prior, as
    the tracker gives it), one radio-bias draw per seed; ``inflate`` False: the companion unaware of
    the bias (the stated variance taken back out). Returns ``(nees of the ok fixes, statuses)``."""
    pos, vel, obs = geometry or _geometry()
    s_true, sd_true = obs[0].position_enu_m, obs[0].velocity_enu_mps
    out, statuses = [], []
    for seed in range(n):
        scn = _scn(range_sigma, rate_sigma, seed=seed)
        rng = np.random.default_rng([11, seed])
        by_uav, _, _ = _reports(scn, pos, vel, obs, rng)
        reps = [r for u in scn.uav_ids for r in by_uav[int(u)][1]]
        if not inflate:
            reps = [replace(r, range_var_m2=r.range_var_m2 - range_sigma ** 2,
                            range_rate_var_m2ps2=r.range_rate_var_m2ps2 - rate_sigma ** 2) for r in reps]
        fix, _ = fuse_reports(reps, consistent_prior(s_true, sd_true, rng), reference_id=scn.muav_id,
                              time_s=0.0, model="absolute")
        statuses.append(fix.status)
        if fix.status == "ok":
            out.append(nees(fix, s_true, sd_true)[0])
    return np.asarray(out), statuses


@pytest.mark.slow
def test_absolute_fix_is_consistent_only_with_the_stated_bias_variance():
    """150 draws of the radios' biases (5 cm, 5 cm/s: ~20x the 20 dB noise), the fusion cases'
    well-conditioned geometry, a consistent 2 m prior, absolute model: with sigma_b^2 added every fix
    is ok, the mean position NEES within [2.3, 3.7] (chi^2_3 mean 3; ~4 standard errors of 150 draws)
    and at most 2 % beyond chi^2_3's 99.9 % point (16.27); ignoring the bias: mean NEES > 100."""
    good, st_good = _nees(0.05, 0.05, inflate=True, geometry=_well_conditioned())
    bad, _ = _nees(0.05, 0.05, inflate=False, geometry=_well_conditioned())
    assert st_good.count("ok") == 150, st_good
    assert 2.3 <= good.mean() <= 3.7, good.mean()
    assert np.mean(good > 16.27) <= 0.02
    assert bad.mean() > 100.0, bad.mean()


@pytest.mark.slow
def test_in_plane_obstacle_bias_inflation_cuts_the_overconfidence():
    """The mission's geometry (obstacle 300 m ahead, in the near-planar formation's plane), 2 cm and
    2 cm/s biases, 150 seeded draws: adding sigma_b^2 cuts the mean position NEES at least 20x
    (measured ~414 -> ~7)."""
    good, _ = _nees(0.02, 0.02, inflate=True)
    bad, _ = _nees(0.02, 0.02, inflate=False)
    assert bad.mean() > 20.0 * good.mean(), (bad.mean(), good.mean())


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 14: in the formation's plane the vertical is weakly observed; a 2 cm "
                   "bias moves the fix metres off and the covariance linearised there is optimistic (mean NEES ~7, "
                   "docs/fusion.md); needs a covariance that accounts for the nonlinearity")
def test_in_plane_obstacle_fix_is_consistent_with_the_stated_bias_variance():
    good, _ = _nees(0.02, 0.02, inflate=True)
    assert 2.3 <= good.mean() <= 3.9, good.mean()
