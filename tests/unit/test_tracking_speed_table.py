"""The speed table of the tracking bench (sitl/tracking_speed.py, issue 14 must-show item)."""

from __future__ import annotations

import numpy as np

from sitl.tracking_bench import main
from sitl.tracking_speed import STEADY_FROM_SCAN, SpeedRow, _q, speed_table, tree_label


def test_quantiles_are_median_p10_p90():
    x = np.arange(101.0)
    assert _q(x) == (50.0, 10.0, 90.0)
    assert all(np.isnan(v) for v in _q([]))


def test_table_has_both_targets_and_the_ratio():
    rows = [SpeedRow("new", 24, (60.0, 50.0, 90.0), (4.0, 3.5, 6.0)),
            SpeedRow("old", 24, (120.0, 100.0, 150.0), (8.0, 7.0, 9.0))]
    t = speed_table(rows, "1.00 / 1.00 / 1.00", "2.00 / 1.00 / 1.00", 3, 2)
    assert "target <= 10" in t and "target <= 5" in t
    assert "| new | 24 | 60.0 (50.0-90.0) | 4.00 (3.50-6.00) |" in t
    assert "detection 0.50, association + fusion 0.50" in t
    assert f"from scan {STEADY_FROM_SCAN} on" in t


def test_tree_label_outside_git_names_no_path(tmp_path):
    assert tree_label(tmp_path) == "<another checkout>"


def test_bad_baseline_is_a_one_line_error(tmp_path, capsys):
    assert main(["--speed-only", "--baseline", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: baseline:")

