"""sitl.mission.compare_runs: two run folders' records compared bit for bit (issue 16)."""
import json

import numpy as np
import pytest

from sitl.mission.compare_runs import compare_runs, main


def _run(tmp_path, name, pos, summary):
    d = tmp_path / name
    d.mkdir()
    np.savez(d / "mission.npz", pos=pos, t=np.arange(3.0), nan=np.array([np.nan, 1.0]))
    np.savez(d / "uav1.npz", cmd=pos[:, 2] * 2)
    (d / "summary.json").write_text(json.dumps(summary))
    return d


SUMMARY = {"status": "ok", "following_error_mean_m": 0.0667, "wall_s": 85.7, "run_dir": "x",
           "min_obstacle_distance_m": {"s2": 14.42}, "presence_events": [["join", "muav", 1, 3.0]]}


def test_identical_records_pass_and_wall_clock_keys_are_ignored(tmp_path):
    pos = np.arange(9.0).reshape(3, 3)
    a = _run(tmp_path, "a", pos, SUMMARY)
    b = _run(tmp_path, "b", pos.copy(), dict(SUMMARY, wall_s=12.0, run_dir="y", presence_events=[]))
    c = compare_runs(a, b)
    assert c.identical, c.differences + c.only_in_one
    assert c.arrays_compared == 4      # pos, t, nan (NaN == NaN in place), cmd
    assert main([str(a), str(b)]) == 0


def test_one_ulp_in_an_array_or_the_summary_is_a_difference(tmp_path):
    pos = np.arange(9.0).reshape(3, 3)
    pos2 = pos.copy()
    pos2[1, 2] = np.nextafter(pos2[1, 2], np.inf)
    a = _run(tmp_path, "a", pos, SUMMARY)
    b = _run(tmp_path, "b", pos2, dict(SUMMARY, following_error_mean_m=np.nextafter(0.0667, 1.0)))
    c = compare_runs(a, b)
    assert not c.identical
    text = "\n".join(c.differences)
    assert "mission.npz:pos" in text and "(1, 2)" in text
    assert "uav1.npz:cmd" in text
    assert "summary.following_error_mean_m" in text
    assert main([str(a), str(b)]) == 1


def test_missing_record_is_a_usage_error(tmp_path, capsys):
    a = _run(tmp_path, "a", np.zeros((3, 3)), SUMMARY)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="mission.npz"):
        compare_runs(a, tmp_path / "empty")
    assert main([str(a), str(tmp_path / "empty")]) == 2
    assert capsys.readouterr().err.startswith("error: run folder:")
