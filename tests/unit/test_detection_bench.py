"""Statistics of the detection bench (sitl.detection_bench): fixed seeds, stated tolerances."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.detection_bench import ideal_pd, integrated_snr_db, latency, main, measure_pfa, pd_curve
from companion.isac.dmrs import DmrsConfig

CFG = DmrsConfig.paper_table1()


def test_integrated_snr_and_ideal_pd():
    assert integrated_snr_db(-20.0, CFG) == pytest.approx(-20.0 + 10 * np.log10(40 * 128))
    # known-noise detector: Pd = Pfa at zero SNR, monotone, ~1 at 20 dB coherent SNR
    assert ideal_pd(-200.0, 1e-6, CFG) == pytest.approx(1e-6, rel=1e-3)
    pd = ideal_pd(np.array([-30.0, -26.0, -22.0, -17.0]), 1e-6, CFG)
    assert np.all(np.diff(pd) > 0) and pd[-1] > 0.999


def test_pfa_fast_within_2x():
    # 1e-3 over >= 1e5 cells: ~170-340 crossings expected, Poisson sd <= 8 %
    res = measure_pfa(1e-3, 100_000, np.random.default_rng(31))
    assert res.cells >= 100_000
    assert 0.5 <= res.ratio <= 2.0, res


def test_pd_fast():
    pts = pd_curve([-30.0, -20.0, 10.0], 30, np.random.default_rng(32))
    pd = [p.pd for p in pts]
    # -30 dB/RE = 7.1 dB coherent: ideal 0.02; -20 dB/RE = 17.1 dB: ideal 1.0 (30 trials)
    assert pd[0] <= 0.2
    assert pd[1] >= 0.85 and pd[2] == 1.0
    assert all(p.false_per_map <= 0.2 for p in pts)


def test_latency_counts_fast():
    (pt,) = latency([2], 2, np.random.default_rng(33))
    # 2 obstacles + friends at 3 distinct ranges (centre UAV: 1) -> 4.6 distinct per UAV
    assert pt.missed_per_sensor == 0.0 and pt.extra_per_sensor <= 0.2
    assert pt.detections_per_sensor == pytest.approx(4.6, abs=0.3)


def test_cli_rejects_too_few_cells(capsys):
    assert main(["--cells", "10"]) == 2
    assert capsys.readouterr().err.startswith("error: cells:")


@pytest.mark.slow
def test_pfa_and_pd_large():
    res = measure_pfa(1e-5, 4_000_000, np.random.default_rng(41))     # ~40 crossings expected
    assert 0.5 <= res.ratio <= 2.0, res
    res = measure_pfa(1e-4, 1_000_000, np.random.default_rng(42))     # ~100
    assert 0.5 <= res.ratio <= 2.0, res
    pts = pd_curve([-22.0, 10.0], 300, np.random.default_rng(43))
    assert pts[0].pd >= 0.9 and pts[1].pd >= 0.99
    assert pts[1].false_per_map <= 0.05
