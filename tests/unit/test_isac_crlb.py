"""CRLB closed form vs a numerically built FIM (companion.isac.crlb)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.isac.crlb import delay_doppler_crlb, paper_printed_crlb, range_rate_crlb
from companion.isac.dmrs import DmrsConfig
from sitl.echo import channel_mean

CONFIGS = {
    "table1": DmrsConfig.paper_table1(),
    "pos2_l0=3_delta1": DmrsConfig(additional_position=2, typea_position=3, cdm_group=1,
                                   n_subcarriers=96, n_symbols=56),
    "pos1_sub6": DmrsConfig(carrier_frequency_hz=3.5e9, subcarrier_spacing_hz=30e3,
                            symbol_duration_s=35.68e-6, n_subcarriers=48, n_symbols=28,
                            additional_position=1),
}


def _numerical_fim(cfg, r, v, gain, sigma2, convention):
    """J = (2 / sigma^2) Re(D^H D), D by central differences of the echo model mean.

    Parameters theta = (r [m], v [m/s], Re b, Im b); raw (uncentred) indices.
    """
    theta = np.array([r, v, gain.real, gain.imag])
    steps = np.array([1e-6, 1e-6, 1e-6 * abs(gain), 1e-6 * abs(gain)])

    def mean(t):
        return channel_mean(t[0], t[1], t[2] + 1j * t[3], cfg, convention).ravel()

    cols = []
    for i in range(4):
        e = np.zeros(4)
        e[i] = steps[i]
        cols.append((mean(theta + e) - mean(theta - e)) / (2 * steps[i]))
    d = np.stack(cols, axis=1)
    return 2.0 / sigma2 * np.real(d.conj().T @ d)


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("convention", ["physical", "paper"])
def test_closed_form_equals_numerical_fim(name, convention, rng):
    cfg = CONFIGS[name]
    for snr_db in (-10.0, 20.0):
        r = rng.uniform(0, cfg.max_range_m)
        v = rng.uniform(-cfg.max_range_rate_mps, cfg.max_range_rate_mps)
        gain = 3.0 * np.exp(1j * rng.uniform(0, 2 * np.pi))
        sigma2 = abs(gain) ** 2 / 10 ** (snr_db / 10)
        crb = np.linalg.inv(_numerical_fim(cfg, r, v, gain, sigma2, convention))
        var_r, var_v = range_rate_crlb(cfg, snr_db)
        np.testing.assert_allclose([crb[0, 0], crb[1, 1]], [var_r, var_v], rtol=1e-6)
        # the unknown gain decouples range from range rate exactly (centred indices)
        assert abs(crb[0, 1]) <= 1e-6 * np.sqrt(crb[0, 0] * crb[1, 1])


def test_delay_doppler_and_range_rate_forms_agree():
    cfg = CONFIGS["table1"]
    var_tau, var_nu = delay_doppler_crlb(cfg, 20.0)
    var_r, var_v = range_rate_crlb(cfg, 20.0)
    c = 299_792_458.0
    assert var_r == pytest.approx(var_tau * c**2 / 4, rel=1e-12)
    assert var_v == pytest.approx(var_nu * c**2 / (4 * cfg.carrier_frequency_hz**2), rel=1e-12)


def test_inverse_in_snr_and_vectorised():
    a = np.array(range_rate_crlb(None, np.array([0.0, 10.0, 20.0])))
    assert a.shape == (2, 3)
    np.testing.assert_allclose(a[:, 0] / a[:, 1], 10.0, rtol=1e-12)
    np.testing.assert_allclose(a[:, 1] / a[:, 2], 10.0, rtol=1e-12)
    assert isinstance(range_rate_crlb()[0], float)


def test_printed_eq38_39_is_below_the_true_bound():
    """The paper's printed bound is not a valid lower bound: it undercuts the FIM one."""
    true = np.array(range_rate_crlb(None, 20.0))
    printed = np.array(paper_printed_crlb(None, 20.0))
    assert np.all(printed < 0.6 * true)


@pytest.mark.parametrize("snr", [np.nan, np.inf, 1000.0, -100.0])
def test_bad_snr_raises(snr):
    with pytest.raises(ValueError, match="snr_db"):
        range_rate_crlb(None, snr)
