"""scripts/reproduce_paper.py end to end (slow): writes the figures, the records and the table."""

import pytest

from sitl.mission.schema import load_run, record_from_run
from sitl.mission.reproduce import main


@pytest.mark.slow
def test_reproduce_writes_table_figures_and_records(tmp_path):
    rc = main(["--out", str(tmp_path), "--deadbeat", "--seeds", "0", "--awpf-dir", str(tmp_path / "none")])
    assert rc == 0
    md = (tmp_path / "table.md").read_text()
    for row in ("FF obstacle error at 276 s", "max following error during avoidance", "collision",
                "mission wall time"):
        assert row in md
    assert "| collision" in md and "COLLISION" not in md
    for fig in ("fig06_trajectories.png", "fig07_following_error.png", "fig_v_velocity.png", "fig10_vfeo_xy.png",
                "fig11_obstacle_error.png", "fig13_formation_276_278.png", "fig14_avoid_chasing.png",
                "fig15_error_chasing.png", "fig16_avoid_following.png", "fig16_avoid_following_distance.png",
                "fig17_error_following.png"):
        assert (tmp_path / fig).stat().st_size > 5000, fig
    run = load_run(tmp_path / "mission_VF")
    assert run.kind == "runner" and (tmp_path / "mission_VF" / "summary.json").is_file()
    rec = record_from_run(run)
    assert rec.meta["scenario"] == "paper" and rec["uav_pos_enu_m"].shape == (401, 5, 3)
