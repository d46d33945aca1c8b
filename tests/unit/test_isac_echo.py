"""Echo synthesis eq. (26)/(31) (sitl.echo) and the SNR models (companion.isac.snr)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.constants import SPEED_OF_LIGHT_MPS
from companion.isac.dmrs import DmrsConfig
from companion.isac.snr import FixedSnr, RadarEquationSnr
from sitl.echo import channel_mean, synthesize_channel

CFG = DmrsConfig.paper_table1()


def _eq26(r, v, gain, cfg, convention):
    """Eq. (26) written out element by element with tau and f_d (independent of the code)."""
    q = cfg.dmrs_subcarrier_indices[None, :]
    w = cfg.dmrs_symbol_indices[:, None]
    tau = 2.0 * r / SPEED_OF_LIGHT_MPS
    f_d = 2.0 * v * cfg.carrier_frequency_hz / SPEED_OF_LIGHT_MPS
    if convention == "paper":          # as printed: +j 2 pi w Ts f_d
        time_phase = 2 * np.pi * w * cfg.symbol_duration_s * f_d
    else:                              # physical Doppler -f_d
        time_phase = -2 * np.pi * w * cfg.symbol_duration_s * f_d
    return gain * np.exp(-2j * np.pi * q * cfg.subcarrier_spacing_hz * tau) * np.exp(1j * time_phase)


@pytest.mark.parametrize("convention", ["physical", "paper"])
def test_mean_matches_eq26(convention, rng):
    for _ in range(5):
        r = rng.uniform(0, CFG.max_range_m)
        v = rng.uniform(-CFG.max_range_rate_mps, CFG.max_range_rate_mps)
        g = rng.normal() + 1j * rng.normal()
        got = channel_mean(r, v, g, CFG, convention)
        np.testing.assert_allclose(got, _eq26(r, v, g, CFG, convention), rtol=0, atol=1e-9 * abs(g))


def test_physical_doppler_is_negative_when_receding():
    # the phase of a receding target (v > 0) must fall from symbol to symbol
    z = channel_mean(0.0, 10.0, 1.0, CFG)
    dphi = np.angle(z[1, 0] / z[0, 0])
    expected = -4 * np.pi * CFG.carrier_frequency_hz * 10.0 * 3 * CFG.symbol_duration_s / SPEED_OF_LIGHT_MPS
    assert np.angle(np.exp(1j * (dphi - expected))) == pytest.approx(0.0, abs=1e-9)
    assert np.sin(expected) * np.sin(dphi) > 0


def test_noise_variance_follows_snr(rng):
    r = rng.uniform(0, 600, 50)
    v = rng.uniform(-90, 90, 50)
    g = 2.0 * np.exp(1j * rng.uniform(0, 2 * np.pi, 50))
    z = synthesize_channel(r, v, CFG, 10.0, rng, gain=g)
    noise = z - channel_mean(r, v, g, CFG)
    var = np.mean(np.abs(noise) ** 2)
    # 256 000 complex samples: relative std of the variance estimate 0.2 %
    assert var == pytest.approx(4.0 / 10.0, rel=0.01)
    assert abs(np.mean(noise)) < 0.01
    # circular: real and imaginary parts equal, uncorrelated
    assert np.var(noise.real) == pytest.approx(np.var(noise.imag), rel=0.02)


def test_default_gain_has_snr_amplitude_and_random_phase(rng):
    z = synthesize_channel(np.full(400, 50.0), np.zeros(400), CFG, 30.0, rng)
    b = np.mean(z * np.conj(channel_mean(50.0, 0.0, 1.0, CFG)), axis=(-2, -1))
    assert np.mean(np.abs(b) ** 2) == pytest.approx(1000.0, rel=0.01)
    # uniform phase: mean resultant length of 400 phases is O(1/sqrt(400))
    assert abs(np.mean(b / np.abs(b))) < 0.2


def test_seeded_and_vectorised():
    a = synthesize_channel([10.0, 200.0], [5.0, -50.0], CFG, [20.0, 0.0], np.random.default_rng(7))
    b = synthesize_channel([10.0, 200.0], [5.0, -50.0], CFG, [20.0, 0.0], np.random.default_rng(7))
    c = synthesize_channel([10.0, 200.0], [5.0, -50.0], CFG, [20.0, 0.0], np.random.default_rng(8))
    assert a.shape == (2, 40, 128) and a.dtype == np.complex128
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    z = synthesize_channel(np.full((2, 3), 100.0), 0.0, CFG, 20.0, np.random.default_rng(1))
    assert z.shape == (2, 3, 40, 128)
    assert synthesize_channel(100.0, 1.0, CFG, 20.0, np.random.default_rng(1)).shape == (40, 128)


def test_radar_equation_snr_model_scales_r_minus_4(rng):
    model = RadarEquationSnr.for_config(CFG)
    snr = model.snr_db(np.array([100.0, 200.0]))
    assert snr[0] - snr[1] == pytest.approx(40 * np.log10(2.0), abs=1e-12)
    g = np.array([1.0, 1.0], dtype=complex)
    z = synthesize_channel([100.0, 200.0], [0.0, 0.0], CFG, model, rng, gain=g)
    noise = z - channel_mean([100.0, 200.0], [0.0, 0.0], g, CFG)
    var = np.mean(np.abs(noise) ** 2, axis=(-2, -1))
    assert var[1] / var[0] == pytest.approx(16.0, rel=0.08)
    assert FixedSnr(20.0).snr_db(np.ones((3, 2))).tolist() == [[20.0, 20.0]] * 3


def test_radar_equation_defaults_are_the_documented_ones():
    # 10 log10(Pt Gt Gr lam^2 rcs / ((4 pi)^3 k T F B L)) written out
    lam = SPEED_OF_LIGHT_MPS / 24e9
    k_t = 1.380649e-23 * 290.0
    lin = 1.0 * 10 ** 5.4 * lam**2 * 1.0 / ((4 * np.pi) ** 3 * k_t * 10 ** 0.7 * 256 * 120e3 * 10 ** 0.3)
    assert RadarEquationSnr().snr_db(1.0) == pytest.approx(10 * np.log10(lin), abs=1e-9)


@pytest.mark.parametrize("args,kwargs,match", [
    ((-1.0, 0.0), {}, "range_m outside"),
    ((CFG.max_range_m, 0.0), {}, "range_m outside"),
    ((700.0, 0.0), {}, "range_m outside"),
    ((np.nan, 0.0), {}, "range_m must be finite"),
    ((10.0, CFG.max_range_rate_mps), {}, "range_rate_mps outside"),
    ((10.0, -150.0), {}, "range_rate_mps outside"),
    ((10.0, np.inf), {}, "range_rate_mps must be finite"),
    ((10.0, 0.0), dict(snr_db=np.nan), "snr_db must be finite"),
    ((10.0, 0.0), dict(snr_db=200.0), "snr_db must be within"),
    ((10.0, 0.0), dict(snr_db=-80.0), "snr_db must be within"),
    ((10.0, 0.0), dict(gain=0.0), "gain must be non-zero"),
    ((10.0, 0.0), dict(gain=np.nan), "gain must be finite"),
    ((10.0, 0.0), dict(convention="radar"), "convention"),
    ((10.0, 0.0), dict(rng=None), "rng"),
    ((10.0, 0.0), dict(config="table1"), "config"),
    (([10.0, 20.0], [0.0, 1.0, 2.0]), {}, None),
])
def test_bad_inputs_raise_value_error(args, kwargs, match):
    kw = dict(config=CFG, snr_db=20.0, rng=np.random.default_rng(0))
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        synthesize_channel(*args, **kw)


def test_bad_snr_model_parameters():
    with pytest.raises(ValueError, match="tx_power_w"):
        RadarEquationSnr(tx_power_w=0.0)
    with pytest.raises(ValueError, match="noise_figure_db"):
        RadarEquationSnr(noise_figure_db=-1.0)
    with pytest.raises(ValueError, match="range_m must be >= min_range_m"):
        RadarEquationSnr().snr_db(0.5)
    with pytest.raises(ValueError, match="value_db"):
        FixedSnr(float("nan"))
