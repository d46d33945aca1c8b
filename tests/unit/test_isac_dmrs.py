"""DM-RS grid vs TS 38.211 and the unambiguous region (companion.isac.dmrs)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.constants import SPEED_OF_LIGHT_MPS
from companion.isac.dmrs import DmrsConfig, first_grating_lobe

# TS 38.211 Table 7.4.1.1.2-3, single-symbol DM-RS, PDSCH mapping type A, l_d = 14.
TS38211_TYPE_A_LD14 = {0: ("l0",), 1: ("l0", 11), 2: ("l0", 7, 11), 3: ("l0", 5, 8, 11)}


def _expected_symbols(pos: int, l0: int, n_slots: int) -> list[int]:
    row = [l0 if p == "l0" else p for p in TS38211_TYPE_A_LD14[pos]]
    return [14 * s + l for s in range(n_slots) for l in row]


def _expected_subcarriers(n_sc: int, delta: int) -> list[int]:
    # configuration type 1: k = 4 n + 2 k' + Delta, k' in {0, 1}
    return sorted(4 * n + 2 * kp + delta for n in range(n_sc // 4 + 1) for kp in (0, 1)
                  if 4 * n + 2 * kp + delta < n_sc)


@pytest.mark.parametrize("pos,l0", [(0, 2), (0, 3), (1, 2), (1, 3), (2, 2), (2, 3), (3, 2)])
@pytest.mark.parametrize("n_slots", [1, 10])
def test_symbol_positions_match_ts38211(pos, l0, n_slots):
    cfg = DmrsConfig(additional_position=pos, typea_position=l0, n_symbols=14 * n_slots)
    assert cfg.dmrs_symbol_indices.tolist() == _expected_symbols(pos, l0, n_slots)


@pytest.mark.parametrize("delta", [0, 1])
@pytest.mark.parametrize("n_sc", [256, 48, 14])
def test_subcarrier_positions_match_type1_comb(delta, n_sc):
    cfg = DmrsConfig(n_subcarriers=n_sc, cdm_group=delta)
    assert cfg.dmrs_subcarrier_indices.tolist() == _expected_subcarriers(n_sc, delta)


def test_table1_grid_is_the_papers():
    cfg = DmrsConfig.paper_table1()
    assert (cfg.carrier_frequency_hz, cfg.subcarrier_spacing_hz, cfg.symbol_duration_s) == (24e9, 120e3, 8.92e-6)
    assert (cfg.n_subcarriers, cfg.n_symbols) == (256, 140)
    assert cfg.channel_shape == (40, 128)          # M_J, N_J of Table 1
    gaps = np.diff(cfg.dmrs_symbol_indices)
    assert gaps.tolist() == ([3, 3, 3, 5] * 10)[:39]   # non-uniform: 3, 3, 3, 5 per slot
    grid = cfg.resource_grid()
    assert grid.sum() == 40 * 128
    assert np.array_equal(np.nonzero(grid.any(axis=1))[0], cfg.dmrs_symbol_indices)
    assert np.array_equal(np.nonzero(grid.any(axis=0))[0], cfg.dmrs_subcarrier_indices)


def test_table1_region_and_bins():
    cfg = DmrsConfig.paper_table1()
    c = SPEED_OF_LIGHT_MPS
    assert cfg.max_range_m == pytest.approx(c / (4 * 120e3), rel=1e-12)
    assert cfg.range_bin_m == pytest.approx(c / (2 * 256 * 120e3), rel=1e-12)
    assert cfg.range_rate_bin_mps == pytest.approx(c / (2 * 24e9 * 140 * 8.92e-6), rel=1e-12)


def _ambiguity(indices, f):
    return np.abs(np.exp(2j * np.pi * np.outer(f, indices)).sum(axis=1)) / len(indices)


def test_range_rate_region_is_half_the_first_strong_grating_lobe():
    """Brute force on a fine grid: the region edge sits at half the first lobe >= 0.5."""
    cfg = DmrsConfig.paper_table1()
    w = cfg.dmrs_symbol_indices
    # region half-width v_max = c f_g / (4 fc Ts): f_g is the lobe, in cycles per symbol
    f_g = cfg.max_range_rate_mps * 4 * cfg.carrier_frequency_hz * cfg.symbol_duration_s / SPEED_OF_LIGHT_MPS
    f = np.linspace(0.0, 1.0, 200_001)       # cycles per symbol index
    a = _ambiguity(w, f)
    # the lobe at f_g is >= 0.5 and is a local maximum
    a_lobe = _ambiguity(w, np.array([f_g - 1e-6, f_g, f_g + 1e-6]))
    assert a_lobe[1] >= 0.5 and a_lobe[1] >= a_lobe[0] and a_lobe[1] >= a_lobe[2]
    # between the main lobe and that lobe nothing reaches 0.5
    main_end = np.argmax(a < 0.5)
    inner = (f > f[main_end]) & (f < f_g - 0.01)
    assert a[inner].max() < 0.5
    # a stronger lobe (0.88) exists beyond: a wider region would be ambiguous
    assert a[(f > f_g + 0.01) & (f < 0.5)].max() > 0.85


def test_uniform_patterns_give_the_nyquist_limits():
    # pos0: one DM-RS symbol per slot, uniform spacing 14 -> classic c/(4 fc 14 Ts)
    cfg = DmrsConfig(additional_position=0)
    c = SPEED_OF_LIGHT_MPS
    assert cfg.max_range_rate_mps == pytest.approx(c / (4 * 24e9 * 14 * 8.92e-6), rel=1e-9)
    assert first_grating_lobe(np.arange(0, 200, 2), 0.5) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("kwargs,match", [
    (dict(n_symbols=100), "n_symbols"),
    (dict(n_symbols=0), "n_symbols"),
    (dict(n_subcarriers=255), "n_subcarriers"),
    (dict(n_subcarriers=2), "n_subcarriers"),
    (dict(n_subcarriers=256.0), "n_subcarriers"),
    (dict(additional_position=4), "additional_position"),
    (dict(typea_position=3), "pos3 requires typea_position 2"),
    (dict(additional_position=1, typea_position=4), "typea_position"),
    (dict(cdm_group=2), "cdm_group"),
    (dict(symbol_duration_s=8.0e-6), "symbol_duration_s"),
    (dict(carrier_frequency_hz=float("nan")), "carrier_frequency_hz"),
    (dict(carrier_frequency_hz=-1.0), "carrier_frequency_hz"),
    (dict(carrier_frequency_hz=30e6), "bandwidth"),
    (dict(subcarrier_spacing_hz=float("inf")), "subcarrier_spacing_hz"),
    (dict(grating_lobe_level=1.5), "grating_lobe_level"),
    (dict(grating_lobe_level=True), "grating_lobe_level"),
    (dict(n_slots_typo=1), None),
])
def test_bad_config_raises_value_error_naming_it(kwargs, match):
    if match is None:
        with pytest.raises(TypeError):
            DmrsConfig(**kwargs)
        return
    with pytest.raises(ValueError, match=match):
        DmrsConfig(**kwargs)


def test_first_grating_lobe_bad_input():
    with pytest.raises(ValueError, match="indices"):
        first_grating_lobe(np.array([3]), 0.5)
    with pytest.raises(ValueError, match="level"):
        first_grating_lobe(np.arange(4), 1.0)
