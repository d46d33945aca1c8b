"""``skyweave reproduce`` end to end at a tiny setting (slow: ~20 in-process missions): every figure of
Section VI exists, is non-empty and has a legend where it draws more than one series; every table
row has one of the five kinds; the run folders load."""

import json

import pytest

from sitl.mission.schema import load_run, record_from_run
from sitl.reproduce.cli import main
from sitl.reproduce.table import KINDS

#: The paper's Section VI figures the command must write.
PAPER_FIGURES = {"6", "7", "v", "8", "9", "10", "11", "13", "14", "15", "16", "17", "18"}


@pytest.mark.slow
def test_reproduce_writes_every_figure_and_kinded_table(tmp_path):
    rc = main(["--out", str(tmp_path), "--deadbeat", "--seeds", "2", "--avoid-seeds", "2", "--awpf-seeds", "2",
               "--sizes", "5,8,12", "--jobs", "2", "--no-progress"])
    assert rc == 0
    figs = json.loads((tmp_path / "figures.json").read_text())
    assert PAPER_FIGURES <= {f["paper_fig"] for f in figs}
    for f in figs:
        assert (tmp_path / f["file"]).stat().st_size > 5000, f["file"]
        assert f["caption"], f["file"]
        if f["n_series"] > 1:
            assert f["has_legend"], f["file"]
    rows = [ln for ln in (tmp_path / "table.md").read_text().splitlines()[2:] if ln.startswith("|")]
    assert len(rows) > 20
    for ln in rows:
        kind = [c.strip() for c in ln.strip("|").split("|")][3]
        assert kind in KINDS, ln
    run = load_run(tmp_path / "mission_VF")
    assert run.kind == "runner" and (tmp_path / "mission_VF" / "summary.json").is_file()
    rec = record_from_run(run)
    assert rec.meta["scenario"] == "paper" and rec["uav_pos_enu_m"].shape == (401, 5, 3)
