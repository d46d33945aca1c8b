"""Label-free tracking end to end on the scene echo (issue 14): every reflector in the maps (obstacles
and the formation's own airframes), batched CFAR detection, friend gating, association, M-of-N
tracks; and the in-process fixedwing mission with ``[sensing] labels = "label-free"``.
Fixed seeds; truth only in the assertions."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from companion.isac.detection import detect
from companion.isac.dmrs import DmrsConfig
from companion.pipeline.track_labelfree import LabelFreeConfig, TrackerMemory, detection_lists, track_labelfree
from companion.scenario import load_scenario
from companion.tracking.records import Scan
from sitl.echo import EchoOptions, synthesize_scene
from sitl.tracking_bench import detection_truth, formation


def test_two_obstacles_confirmed_no_friend_track():
    cfg_d = DmrsConfig.paper_table1()
    pos0, vel = formation(5)
    op0 = np.array([[380.0, 60.0, 112.0], [300.0, -120.0, 92.0]])
    ov = np.array([[-4.0, 0.0, 0.0], [0.0, 3.0, 0.5]])
    cfg = LabelFreeConfig(max_range_m=cfg_d.max_range_m)
    mem = TrackerMemory()
    friends = gated = 0
    for k in range(4):
        t = float(k)
        pos, op = pos0 + vel * t, op0 + ov * t
        scene = synthesize_scene(pos, vel, op, ov, np.random.default_rng([7, k]), snr_db=20.0, config=cfg_d,
                                 options=EchoOptions())
        lists = detection_lists(detect(scene.channels, cfg_d), range(1, 6), t, pos, vel)
        lab = detection_truth(scene, Scan.from_lists(lists, t), cfg_d)
        out = track_labelfree(lists, mem, t, cfg, 1)
        mem = out.memory
        is_friend = (lab < 0) & (lab > -99)
        friends += int(is_friend.sum())
        gated += int((out.friend_mask & is_friend).sum())
    # 80 friend echoes, fewer peaks (friends at nearly equal range and rate merge in one cell)
    assert friends >= 30 and gated == friends                     # every friend detection gated out
    conf = [tr for tr in mem.tracks if tr.status == "confirmed"]
    assert len(conf) == 2                                         # 3 of 4 scans: both confirmed, nothing else
    for tr in conf:
        err = np.min(np.linalg.norm(op - tr.estimate.position_enu_m, axis=1))
        sig = float(np.sqrt(np.trace(tr.estimate.covariance[:3, :3])))
        assert err < max(4.0 * sig, 0.5), (err, sig)
        assert np.min(np.linalg.norm(pos - tr.estimate.position_enu_m, axis=1)) > 50.0


@pytest.mark.slow
def test_fixedwing_mission_label_free_tracks_s2():
    from sitl.mission.runner import run_mission

    scn = load_scenario("fixedwing")
    scn = dc.replace(scn, duration_s=12.0, obstacles=tuple(o for o in scn.obstacles if o.appear_s < 12.0),
                     sensing=dc.replace(scn.sensing, labels="label-free"))
    rec = run_mission(scn)
    scans = [e for e in rec.events if e["kind"] == "labelfree-scan"]
    assert len(scans) == 12
    assert all(e["friend_confirmed"] == 0 for e in scans)
    kinds = [(e["kind"], e.get("track")) for e in rec.events if e["kind"].startswith("track-")]
    assert ("track-confirmed", "T1") in kinds
    s2 = [e for e in scans if 5.0 <= e["time_s"] <= 8.0]          # s2 in view 3-9 s: confirmed by 5 s
    assert all(e["confirmed"] == 1 and e["unmatched_confirmed"] == 0 for e in s2)
