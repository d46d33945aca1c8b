"""companion.recorder: crash-consistent chunked records (issue 13 items 5 and 8, row 6)."""

import errno
import json

import numpy as np
import pytest

from companion import recorder as R
from sitl.mission.run_folder import RunFolderError, merge_main, prepare_run_dir


def _rows(n: int, start: int = 0) -> dict[str, list]:
    return {"time_s": [0.5 * k for k in range(start, start + n)],
            "pos_enu_m": [np.full(3, float(k)) for k in range(start, start + n)]}


def test_chunks_are_written_at_each_boundary(tmp_path):
    rec = R.ChunkedRecord(tmp_path, "uav3", chunk_rows=4)
    rows = {"time_s": [], "pos_enu_m": []}
    written = []
    for k in range(11):
        rows["time_s"].append(0.5 * k)
        rows["pos_enu_m"].append(np.full(3, float(k)))
        written.append(rec.flush(rows))
    # one chunk exactly when rows 4 and 8 are complete, none in between
    assert [k for k, w in enumerate(written) if w] == [3, 7]
    assert [p.name for p in R.part_files(tmp_path, "uav3")] == ["uav3.part0000.npz", "uav3.part0001.npz"]
    part = R.load_part(tmp_path, "uav3")
    assert part.state == R.PARTIAL and part.rows == 8          # the 3 rows after the last chunk are not on disk
    np.testing.assert_array_equal(part.arrays["time_s"], 0.5 * np.arange(8))
    np.testing.assert_array_equal(part.arrays["pos_enu_m"][:, 0], np.arange(8.0))


def test_close_writes_the_complete_record_and_removes_parts(tmp_path):
    rec = R.ChunkedRecord(tmp_path, "world", chunk_rows=3)
    rows = _rows(7)
    rec.flush(rows)
    rec.events.append({"kind": "collision", "time_s": 1.0})
    rec.close(rows, {"events": list(rec.events)}, {"uav_ids": np.array([1, 2])})
    assert R.part_files(tmp_path, "world") == []
    part = R.load_part(tmp_path, "world")
    assert part.state == R.COMPLETE and part.rows == 7
    assert part.meta["record"] == {"complete": True, "rows": 7, "chunk_rows": 3, "parts_written": 2}
    np.testing.assert_array_equal(part.arrays["uav_ids"], [1, 2])
    assert part.meta["events"] == [{"kind": "collision", "time_s": 1.0}]


def test_ragged_rows_of_an_interrupted_cycle_are_cut_to_whole_rows(tmp_path):
    rec = R.ChunkedRecord(tmp_path, "muav", chunk_rows=2)
    rows = _rows(5)
    rows["time_s"].append(9.9)          # a stop between two fields of cycle 5
    rec.close(rows, {})
    part = R.load_part(tmp_path, "muav")
    assert part.rows == 5 and part.arrays["pos_enu_m"].shape == (5, 3)


def test_missing_and_events_only(tmp_path):
    assert R.load_part(tmp_path, "uav9").state == R.MISSING
    log = R.EventLog(tmp_path / "uav9.events.jsonl")
    log.append({"kind": "muav-lost", "time_s": 2.0})
    with open(tmp_path / "uav9.events.jsonl", "a") as fh:
        fh.write('{"kind": "torn')          # a kill in the middle of a line
    part = R.load_part(tmp_path, "uav9")
    assert part.state == R.PARTIAL and part.rows == 0
    assert part.meta["events"] == [{"kind": "muav-lost", "time_s": 2.0}]


def _enospc(*a, **k):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_disk_full_raises_diskfull_and_leaves_no_half_file(tmp_path, monkeypatch):
    good = tmp_path / "summary.json"
    R.atomic_write_text(good, json.dumps({"status": "ok"}))
    monkeypatch.setattr(R.os, "fsync", _enospc)     # ENOSPC surfaces at flush / fsync on a full disk
    with pytest.raises(R.DiskFull, match="disk full writing .*summary.json"):
        R.atomic_write_text(good, json.dumps({"status": "failed"}))
    assert json.loads(good.read_text()) == {"status": "ok"}       # the previous summary is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]   # no temporary file left
    rec = R.ChunkedRecord(tmp_path, "uav2", chunk_rows=2)
    with pytest.raises(R.DiskFull):
        rec.flush(_rows(2))
    assert R.part_files(tmp_path, "uav2") == [] and rec.rows_written == 0


def test_disk_full_during_np_savez(tmp_path, monkeypatch):
    monkeypatch.setattr(np, "savez", _enospc)
    with pytest.raises(R.DiskFull):
        R.atomic_savez(tmp_path / "mission.npz", {"a": np.zeros(3)})
    assert list(tmp_path.iterdir()) == []


def test_other_os_errors_pass_through(tmp_path):
    with pytest.raises(FileNotFoundError):
        R.atomic_write_text(tmp_path / "no" / "such" / "x.json", "{}")


def test_chunk_rows_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="chunk_rows"):
        R.ChunkedRecord(tmp_path, "x", chunk_rows=0)


def test_no_run_dir_is_a_noop():
    rec = R.ChunkedRecord(None, "uav1", chunk_rows=1)
    assert rec.flush(_rows(5)) == 0 and rec.close(_rows(5), {}) is None
    rec.events.append({"kind": "x"})
    assert list(rec.events) == [{"kind": "x"}]


def test_out_folder_refused_unless_overwrite(tmp_path):
    d = tmp_path / "run"
    prepare_run_dir(d, overwrite=False)         # new: fine
    prepare_run_dir(d, overwrite=False)         # empty: fine
    (d / "logs").mkdir()
    (d / "uav1.npz").write_bytes(b"old")
    (d / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="--out: .* not empty .*--overwrite"):
        prepare_run_dir(d, overwrite=False)
    prepare_run_dir(d, overwrite=True)
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"]     # only a run's files are removed


def test_merge_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert merge_main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: RUN: {tmp_path} has no launch.json (not a mission run folder)"]
