"""Range / range-rate estimators (companion.isac.estimators) against the truth and the CRLB."""

from __future__ import annotations

import numpy as np
import pytest

from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import (RangeDopplerEstimate, estimate, estimate_arrays,
                                       estimate_batch, to_report)
from companion.records import RangeDopplerReport, UavState
from sitl.echo import synthesize_channel

CFG = DmrsConfig.paper_table1()
R_MAX, V_MAX = CFG.max_range_m, CFG.max_range_rate_mps


def _range_err(est, true):
    """Range error modulo the exact range period (r and r + R_MAX give the same channel)."""
    return (np.asarray(est) - true + R_MAX / 2) % R_MAX - R_MAX / 2


def _targets(rng, n):
    r = rng.uniform(0, R_MAX, n)
    v = rng.uniform(-V_MAX, V_MAX, n)
    # include the corners of the region
    r[:4] = [0.0, 1e-3, R_MAX - 1e-3, 0.5 * R_MAX]
    v[:4] = [-V_MAX, V_MAX - 1e-3, 0.0, -V_MAX + 1e-3]
    return r, v


@pytest.mark.parametrize("convention", ["physical", "paper"])
def test_refined_is_exact_without_noise(convention, rng):
    r, v = _targets(rng, 64)
    z = synthesize_channel(r, v, CFG, 150.0, rng, gain=1.0, convention=convention)
    e = estimate_arrays(z, CFG, "refined", convention=convention)
    assert np.max(np.abs(_range_err(e.range_m, r))) < 1e-6
    assert np.max(np.abs(e.range_rate_mps - v)) < 1e-6
    assert np.all((e.range_m >= 0) & (e.range_m < R_MAX))
    assert np.all(e.snr_db > 100.0)


@pytest.mark.parametrize("convention", ["physical", "paper"])
def test_paper_is_bin_limited_without_noise(convention, rng):
    """eq. (27)-(30): the range error is at most half a bin; the sign of r_dot is physical."""
    r, v = rng.uniform(0, R_MAX, 200), rng.uniform(-40.0, 40.0, 200)
    z = synthesize_channel(r, v, CFG, 150.0, rng, gain=1.0, convention=convention)
    e = estimate_arrays(z, CFG, "paper", convention=convention)
    assert np.max(np.abs(_range_err(e.range_m, r))) <= CFG.range_bin_m / 2 + 1e-9
    # the uniform-spacing assumption of eq. (28) costs up to ~0.6 bin at |v| <= 40 m/s
    assert np.max(np.abs(e.range_rate_mps - v)) <= 0.65 * CFG.range_rate_bin_mps
    np.testing.assert_allclose(e.range_var_m2, CFG.range_bin_m**2 / 12, rtol=1e-3)
    receding = estimate(synthesize_channel(50.0, 20.0, CFG, 150.0, rng, gain=1.0,
                                           convention=convention), CFG, "paper", convention=convention)
    assert receding.range_rate_mps > 15.0


def test_refined_unbiased_and_at_the_crlb_at_20db(rng):
    """400 trials at 20 dB. RMSE/sqrt(CRLB) has a sampling std of ~3.5 % at n = 400,
    so [0.85, 1.15] is > 4 sigma wide; bias tolerance is 4 standard errors."""
    n, snr = 400, 20.0
    r, v = rng.uniform(0, R_MAX, n), rng.uniform(-V_MAX, V_MAX, n)
    z = synthesize_channel(r, v, CFG, snr, rng)
    e = estimate_arrays(z, CFG, "refined")
    er, ev = _range_err(e.range_m, r), e.range_rate_mps - v
    var_r, var_v = range_rate_crlb(CFG, snr)
    assert abs(np.mean(er)) < 4 * np.sqrt(var_r / n)
    assert abs(np.mean(ev)) < 4 * np.sqrt(var_v / n)
    assert 0.85 < np.sqrt(np.mean(er**2) / var_r) < 1.15
    assert 0.85 < np.sqrt(np.mean(ev**2) / var_v) < 1.15
    # its own SNR and variance figures are consistent with the truth
    assert abs(np.median(e.snr_db) - snr) < 0.2
    np.testing.assert_allclose(np.median(e.range_var_m2), var_r, rtol=0.05)
    np.testing.assert_allclose(np.median(e.range_rate_var_m2ps2), var_v, rtol=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("snr", [0.0, 10.0, 30.0])
@pytest.mark.parametrize("convention", ["physical", "paper"])
def test_refined_at_the_crlb_many_trials(snr, convention, rng):
    """2000 trials: ratio within [0.92, 1.10] (sampling std ~1.6 %), bias < 4 standard errors."""
    n = 2000
    r, v = rng.uniform(0, R_MAX, n), rng.uniform(-V_MAX, V_MAX, n)
    z = synthesize_channel(r, v, CFG, snr, rng, convention=convention)
    e = estimate_arrays(z, CFG, "refined", convention=convention)
    er, ev = _range_err(e.range_m, r), e.range_rate_mps - v
    var_r, var_v = range_rate_crlb(CFG, snr)
    assert abs(np.mean(er)) < 4 * np.sqrt(var_r / n)
    assert abs(np.mean(ev)) < 4 * np.sqrt(var_v / n)
    assert 0.92 < np.sqrt(np.mean(er**2) / var_r) < 1.10
    assert 0.92 < np.sqrt(np.mean(ev**2) / var_v) < 1.10


def test_batch_equals_single(rng):
    r, v = rng.uniform(0, R_MAX, 5), rng.uniform(-V_MAX, V_MAX, 5)
    z = synthesize_channel(r, v, CFG, 10.0, rng)
    for method in ("refined", "paper"):
        batch = estimate_batch(z, CFG, method)
        assert len(batch) == 5
        for i, b in enumerate(batch):
            s = estimate(z[i], CFG, method)
            assert isinstance(s, RangeDopplerEstimate) and s.method == method
            np.testing.assert_allclose([b.range_m, b.range_rate_mps, b.snr_db],
                                       [s.range_m, s.range_rate_mps, s.snr_db], rtol=1e-9, atol=1e-12)


def test_to_report_carries_state_and_sign(rng):
    z = synthesize_channel(120.0, 12.5, CFG, 20.0, rng)
    est = estimate(z, CFG)
    state = UavState(uav_id=3, time_s=4.5, position_enu_m=[1.0, 2.0, 100.0],
                     velocity_enu_mps=[20.0, 0.0, 0.0])
    rep = to_report(est, state)
    assert isinstance(rep, RangeDopplerReport)
    assert (rep.uav_id, rep.time_s, rep.estimator) == (3, 4.5, "refined")
    assert rep.range_m == est.range_m and rep.range_rate_mps == pytest.approx(12.5, abs=0.02)
    assert rep.range_var_m2 == est.range_var_m2 > 0
    np.testing.assert_array_equal(rep.sensor_position_enu_m, [1.0, 2.0, 100.0])
    assert est.to_report(state, time_s=5.0).time_s == 5.0
    with pytest.raises(ValueError, match="state"):
        to_report(est, "uav3")


GOOD = synthesize_channel(100.0, 5.0, CFG, 20.0, np.random.default_rng(0))


def _with(idx, value):
    z = GOOD.copy()
    z[idx] = value
    return z


@pytest.mark.parametrize("channel,kwargs,match", [
    (GOOD[:, :127], {}, r"shape \(40, 128\)"),
    (GOOD.T, {}, r"shape \(40, 128\)"),
    (GOOD[0], {}, r"shape \(40, 128\)"),
    (GOOD[None], {}, r"shape \(40, 128\)"),
    (_with((3, 7), np.nan), {}, "finite"),
    (_with((0, 0), np.inf), {}, "finite"),
    (np.zeros((40, 128), complex), {}, "zero energy"),
    (np.full((40, 128), "a"), {}, "complex array"),
    (GOOD, dict(method="fft"), "method"),
    (GOOD, dict(convention="radar"), "convention"),
    (GOOD, dict(range_oversample=0), "range_oversample"),
    (GOOD, dict(rate_oversample=2.5), "rate_oversample"),
    (GOOD, dict(newton_iterations=-1), "newton_iterations"),
    (GOOD, dict(config="table1"), "config"),
])
def test_bad_inputs_raise_value_error(channel, kwargs, match):
    with pytest.raises(ValueError, match=match):
        estimate(channel, **kwargs)


def test_bad_batch_shapes():
    with pytest.raises(ValueError, match=r"\[P, 40, 128\]"):
        estimate_batch(GOOD)
    with pytest.raises(ValueError, match=r"\[P, 40, 128\]"):
        estimate_arrays(np.zeros((0, 40, 128), complex))
    with pytest.raises(ValueError, match="finite"):
        estimate_batch(np.stack([GOOD, _with((1, 1), np.nan)]))
