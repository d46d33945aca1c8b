"""Issue 14 item 4: ``[links]`` faults on the DETECTIONS topic (label-free sensing), multi-process.

The identity scenario (5 UAVs on the kinematic stand-in, 45 s, one head-on obstacle from 14 s that
passes 0.3 m from u_1's VFT track at 30 s) with ``--labels label-free`` and a
``[links.zenoh.detections]`` table: 15 % random loss and a 4 s blackout (20-24 s) of every
companion's DETECTIONS to the MUAV. Lockstep: every dropped list is in the fault log on its own
link, the MUAV's scans stand in for exactly those lists (an empty list at the UAV's STATE, so its
airframe echo stays friend-gated), no scan runs in the blackout (the tracks coast, no miss), the
obstacle's track survives it, no friend is ever confirmed, no collision. Real time (25 s): the same
flow is impaired the same way (the blackout's scans are absent, the UAVs' links log loss and
blackout, each list dropped at a scan's instant is stood in for).
"""

from pathlib import Path

import numpy as np
import pytest

from sitl.mission.labelfree_record import track_counts
from sitl.mission.launcher import run
from sitl.mission.mesh_record import load_faults, load_run

pytestmark = pytest.mark.sitl

SCENARIO = Path(__file__).parent / "scenarios" / "identity.toml"
LOSS = 0.15
BLACKOUT_S = (20.0, 24.0)
LINKS = f"""
[links.zenoh.detections]
loss_prob = {LOSS}
blackout_windows_s = [[{BLACKOUT_S[0]}, {BLACKOUT_S[1]}]]
"""


def _fly(tmp_path_factory, name: str, *extra: str):
    d = tmp_path_factory.mktemp(name)
    scn = d / "identity_detections_faults.toml"
    scn.write_text(SCENARIO.read_text() + LINKS)
    summary = run([str(scn), "--out", str(d / "run"), "--quiet", "--no-plots", "--model", "kinematic",
                   "--labels", "label-free", *extra])
    return summary, load_run(d / "run"), d / "run"


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    return _fly(tmp_path_factory, "lockstep")


def _scans(r) -> list[dict]:
    return [e for e in r.meta["events"] if e["kind"] == "labelfree-scan"]


def test_lockstep_detections_faults_logged_stood_in_and_no_friend_track(lockstep):
    s, r, d = lockstep
    assert s["status"] in ("ok", "degraded"), s["status"]
    assert not s["collision"]
    faults = load_faults(d)
    assert {f.link.split(" ")[0] for f in faults} == {"zenoh.detections"}      # only the DETECTIONS flow
    links = {f.link for f in faults}
    assert links == {f"zenoh.detections uav{u}->muav" for u in range(1, 6)}, links
    kinds = {f.kind.value for f in faults}
    assert kinds == {"loss", "blackout"}, kinds
    # blackout: the 4 scans at 20, 21, 22, 23 s of all 5 UAVs
    black = [f for f in faults if f.kind.value == "blackout"]
    assert len(black) == 4 * 5 and all(BLACKOUT_S[0] <= f.time_s < BLACKOUT_S[1] for f in black)
    # random loss: 15 % of the other 41 scans x 5 lists, +-5 sigma
    lost = [f for f in faults if f.kind.value == "loss"]
    n = (45 - 4) * 5
    assert abs(len(lost) - LOSS * n) < 5 * np.sqrt(n * LOSS * (1 - LOSS)), (len(lost), n)
    # every scan: lists received + stood in = the 5 UAVs, the stand-ins exactly the lists lost then
    scans = _scans(r)
    lost_at = {}
    for f in lost:
        lost_at[round(f.time_s, 6)] = lost_at.get(round(f.time_s, 6), 0) + 1
    assert scans and all(e["lists"] + e["lists_lost"] == 5 for e in scans), scans[:3]
    for e in scans:
        assert e["lists_lost"] == lost_at.get(round(e["time_s"], 6), 0), e
    assert sum(e["lists_lost"] for e in scans) > 0                       # not vacuous
    # no scan in the blackout (nothing received: the tracks coast), one every other second
    times = {round(e["time_s"], 6) for e in scans}
    assert not any(BLACKOUT_S[0] <= t < BLACKOUT_S[1] for t in times)
    all_lost = {t for t, c in lost_at.items() if c == 5}
    assert times == {float(t) for t in range(45)} - {20.0, 21.0, 22.0, 23.0} - all_lost
    # tracks from measurements only: no friend ever confirmed, the obstacle's one track survives the blackout
    c = track_counts(r.arrays)
    assert c["friend_track_cycles"] == 0 and c["false_confirmed_tracks"] == 0, c
    conf = [e for e in r.meta["events"] if e["kind"] == "track-confirmed"]
    assert len(conf) == 1 and conf[0]["time_s"] < BLACKOUT_S[0], conf
    assert not [e for e in r.meta["events"] if e["kind"] == "track-deleted"]
    ids = r["lf_track_id"]
    k0, k1 = int(BLACKOUT_S[0] / 0.5) - 1, int(BLACKOUT_S[1] / 0.5) + 1
    assert np.isfinite(ids[k0:k1 + 1, 0]).all() and len(set(ids[k0:k1 + 1, 0].tolist())) == 1


def test_realtime_detections_faults_on_the_same_flow(tmp_path_factory):
    s, r, d = _fly(tmp_path_factory, "realtime", "--clock", "realtime", "--duration", "25")
    assert not s["collision"]
    faults = load_faults(d)
    det = [f for f in faults if f.link.startswith("zenoh.detections ")]
    # real time: only the lists that reached the MUAV within its wait go through the link (a late one
    # is lost before it, not logged), so on a loaded machine a UAV may show no fault in 25 s
    links = {f.link for f in det}
    assert links <= {f"zenoh.detections uav{u}->muav" for u in range(1, 6)} and len(links) >= 3, links
    assert {f.link.split(" ")[0] for f in faults} == {"zenoh.detections"}
    assert any(f.kind.value == "blackout" for f in det) and any(f.kind.value == "loss" for f in det)
    scans = _scans(r)
    assert scans and not any(BLACKOUT_S[0] <= e["time_s"] < BLACKOUT_S[1] for e in scans)
    # each list a link dropped at a scan's instant is stood in for (real time may lose more: late lists)
    at = {round(e["time_s"], 6) for e in scans}
    dropped = sum(1 for f in det if f.kind.value == "loss" and round(f.time_s, 6) in at)
    assert dropped > 0 and sum(e["lists_lost"] for e in scans) >= dropped
