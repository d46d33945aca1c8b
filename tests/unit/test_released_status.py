"""Issue 13 item 2 / item 3: a UAV released for good (disarmed, a pilot mode change) is reported
lost, and ``skyweave mission merge`` exits with the documented status codes."""

from __future__ import annotations

import pytest

from sitl.mission import run_folder
from sitl.mission.status import EXIT_CODES, exit_code, final_status, released_uavs


def _auth(t, u, to, cause):
    return {"kind": "authority", "time_s": t, "uav_id": u, "to": to, "cause": cause}


def test_released_uavs_is_the_last_authority_transition():
    ev = [_auth(0.5, 1, "engaged", "engage"), _auth(0.5, 2, "engaged", "engage"),
          _auth(6.0, 1, "released", "disarmed"),                         # glides down, never re-engaged
          _auth(7.0, 2, "released", "mode changed to FBWA, not requested by the companion"),
          _auth(20.0, 2, "engaged", "engage requested (gcs)"),            # back in the formation
          {"kind": "autopilot-armed", "time_s": 6.0, "uav_id": 1, "armed": False}]
    assert released_uavs(ev) == {1: "disarmed"}
    assert released_uavs(list(reversed(ev))) == {1: "disarmed"}          # by time, not by order
    assert released_uavs([_auth(0.5, 3, "engaged", "engage")]) == {}
    assert released_uavs([]) == {}


@pytest.mark.parametrize("events, want", [
    ([_auth(6.0, 1, "released", "disarmed")], "uav-lost"),               # the glide that ended `ok` before
    ([_auth(6.0, 1, "released", "disarmed"), {"kind": "ground-impact", "uav_id": 1}], "ground-impact"),
    ([_auth(6.0, 1, "released", "disarmed"), _auth(9.0, 1, "engaged", "engage")], "ok"),
])
def test_a_uav_released_for_good_makes_the_mission_uav_lost(events, want):
    lost = sorted(set(released_uavs(events)))
    s = final_status("ok", events, lost)
    assert s == want and exit_code(s) == {"ok": 0, "uav-lost": 4, "ground-impact": 5}[want]


def test_summarize_counts_a_released_uav_as_lost():
    """Through the summary of a real (in-process) record presented as a mesh run: with UAV 2's
    companion released at 1 s (disarmed) and never re-engaged, the status is ``uav-lost`` and the
    cause is in ``released_uavs``; without that event, ``ok``."""
    from sitl.mission import schema as S
    from sitl.mission.runner import run_mission
    from sitl.mission.summary import summarize
    from tests.unit.test_mission_runner import _short

    run = S.run_from_record(run_mission(_short()))
    u2 = int(run.arrays["uav_ids"][1])

    def mesh(extra):
        return S.Run(dict(run.arrays), {"events": [*run.events, *extra], "info": {"status": "ok"}, "mesh": {}}, "mesh")

    assert summarize(mesh([])).status == "ok"
    s = summarize(mesh([_auth(0.5, u2, "engaged", "engage"), _auth(1.0, u2, "released", "disarmed")]))
    assert s.status == "uav-lost" and s.lost_uavs == [u2] and s.released_uavs == {str(u2): "disarmed"}
    assert exit_code(s.status) == 4


@pytest.mark.parametrize("status", ["ok", "collision", "uav-lost", "ground-impact", "degraded", "interrupted",
                                    "failed: launcher died (merged afterwards by `skyweave mission merge`)"])
def test_merge_exits_with_the_documented_code(status, monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(run_folder, "remerge", lambda run, plots=False: {"status": status, "run_dir": str(run)})
    rc = run_folder.merge_main([str(tmp_path)])
    want = EXIT_CODES["failed"] if status.startswith("failed") else EXIT_CODES[status]
    assert rc == want and (rc == 0) == (status == "ok")
    assert status in capsys.readouterr().out
