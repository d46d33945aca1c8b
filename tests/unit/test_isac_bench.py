"""Smoke test of the sensing benchmark (sitl.bench_sensing): table, PNG, JSON, threshold logic."""

from __future__ import annotations

import json

import pytest

from sitl.bench_sensing import (
    BenchRow,
    format_table,
    main,
    run_benchmark,
    threshold_snr_db,
)


def test_bench_runs_and_writes_outputs(tmp_path):
    out = tmp_path / "bs"
    assert main(["--trials", "12", "--snr-db", "20", "--out", str(out), "--no-progress",
                 "--timing-reps", "2"]) == 0
    assert (out / "rmse_vs_snr.png").stat().st_size > 10_000
    data = json.loads((out / "results.json").read_text())
    assert {r["method"] for r in data["rows"]} == {"refined", "paper"}
    refined = [r for r in data["rows"] if r["method"] == "refined"][0]
    # 12 trials: loose, but the refined estimator is orders of magnitude below the paper's
    assert refined["range_ratio"] < 2.0 and refined["range_rate_ratio"] < 2.0


def test_same_seed_same_numbers():
    a = run_benchmark(trials=6, snrs_db=(0.0,), seed=5, timing_reps=1, progress=False)
    b = run_benchmark(trials=6, snrs_db=(0.0,), seed=5, timing_reps=1, progress=False)
    key = lambda res: [(r.range_rmse_m, r.range_rate_rmse_mps) for r in res.rows]  # noqa: E731
    assert key(a) == key(b)
    assert "threshold" in format_table(a) or "no breakdown" in format_table(a)


def _row(snr, ratio):
    return BenchRow(snr, "refined", 10, ratio, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0)


def test_threshold_logic():
    rows = [_row(-20, 5.0), _row(-15, 1.3), _row(-10, 1.1), _row(0, 1.0)]
    assert threshold_snr_db(rows) == (-10, -15)
    assert threshold_snr_db([_row(0, 1.0), _row(5, 1.0)]) == (0, None)
    assert threshold_snr_db([_row(0, 2.0)]) == (None, 0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="trials"):
        run_benchmark(trials=1, progress=False)
    with pytest.raises(ValueError, match="method"):
        run_benchmark(trials=4, methods=("fft",), progress=False)
    with pytest.raises(SystemExit):
        main(["--trials", "1"])
