"""Issue 14 item 4 (pure): ``[links]`` faults on the DETECTIONS topic (label-free sensing).

The flow is named like the others (``zenoh.detections``, ``zenoh.all`` covers it), has its own
per-link seed, and the MUAV's stand-in for a lost list keeps the lost UAV's friend echo gated."""

import numpy as np
import pytest

from companion.faults import LinkImpairment
from companion.linkfaults import _FLOW_CODE, ReceiveFaults, check_link_names, link_rng, zenoh_chain
from companion.mesh.messages import StateMsg
from companion.mesh.proc import FLOW_OF_KIND
from companion.muav_labelfree import lost_list_stand_ins
from companion.scenario import SCENARIO_DIR, loads_scenario
from companion.tracking.friends import friend_mask, predict_friend_measurements
from companion.tracking.records import DetectionList, Scan

BASE = (SCENARIO_DIR / "fixedwing.toml").read_text()


def test_detections_flow_is_a_named_link_with_its_own_seed():
    s = loads_scenario(BASE + "[links.zenoh.detections]\nloss_prob = 0.3\njitter_s = 0.2\n")
    assert set(s.link_impairments) == {"zenoh.detections"}
    check_link_names({"zenoh.detections": LinkImpairment(loss_prob=0.1)})
    with pytest.raises(ValueError, match="zenoh.detection"):
        check_link_names({"zenoh.detection": LinkImpairment(loss_prob=0.1)})
    assert FLOW_OF_KIND["detections"] == "detections"
    # zenoh.all covers DETECTIONS when it has no table of its own; node.muav in series
    links = {"zenoh.all": LinkImpairment(loss_prob=0.2), "node.muav": LinkImpairment(blackout_windows_s=((1.0, 2.0),))}
    assert [n for n, _ in zenoh_chain(links, "detections", "uav2", "muav")] == ["zenoh.all", "node.muav"]
    links["zenoh.detections"] = LinkImpairment(loss_prob=0.5)
    assert [n for n, _ in zenoh_chain(links, "detections", "uav2", "muav")] == ["zenoh.detections", "node.muav"]
    # its own stream, and the older flows' streams unchanged by the new flow (codes appended)
    a = link_rng(7, "zenoh.detections", "uav2", "muav").random(4)
    for other in ("zenoh.states", "zenoh.reports", "zenoh.vfts", "zenoh.obstacles"):
        assert not np.array_equal(a, link_rng(7, other, "uav2", "muav").random(4))
    assert _FLOW_CODE["zenoh.states"] == 1 and _FLOW_CODE["zenoh.obstacles"] == 4  # older patterns kept
    rf = ReceiveFaults({"zenoh.detections": LinkImpairment(loss_prob=1.0)}, 7, "muav")
    assert rf.active and rf.channel("detections", "uav3") is not None and rf.channel("states", "uav3") is None


def _state(u, p, v):
    return StateMsg(uav_id=u, cycle=0, time_s=10.0, position_enu_m=np.asarray(p, float),
                    velocity_enu_mps=np.asarray(v, float))


def test_lost_list_stand_in_keeps_the_lost_uavs_friend_echo_gated():
    pos = np.array([[0.0, 0.0, 100.0], [20.0, 5.0, 100.0], [0.0, 45.0, 103.0], [-60.0, 10.0, 97.0]])
    vel = np.array([[25.0, 0.0, 0.0], [25.0, 0.3, 0.0], [24.8, 0.0, 0.1], [25.0, -0.2, 0.0]])
    r, rd, _ = predict_friend_measurements(pos, vel)
    # sensor uav1 sees uav2's airframe (range r[0, 1], rate rd[0, 1]); uav2's own list was lost
    hit = DetectionList(1, 10.0, pos[0], vel[0], np.array([r[0, 1]]), np.array([rd[0, 1]]), np.array([1e-4]),
                        np.array([1e-4]), np.array([30.0]), np.zeros(1, bool))
    others = {u: DetectionList(u, 10.0, pos[u - 1], vel[u - 1], *(np.zeros(0),) * 5, np.zeros(0, bool)) for u in (3, 4)}
    got = {1: hit, **others}
    states = {u: _state(u, pos[u - 1], vel[u - 1]) for u in (1, 2, 3, 4)}
    stand = lost_list_stand_ins(got, states, 10.0)
    assert set(stand) == {2} and len(stand[2]) == 0
    np.testing.assert_array_equal(stand[2].sensor_position_enu_m, pos[1])
    without = friend_mask(Scan.from_lists(list(got.values()), 10.0))[0]
    with_ = friend_mask(Scan.from_lists([*got.values(), *stand.values()], 10.0))[0]
    assert not without[0], "without the stand-in the lost UAV's echo is not predicted"
    assert with_[0], "with the stand-in it is gated as a friend"
    # nothing to stand in for when every list arrived; a list of a UAV without STATE is kept as it is
    assert lost_list_stand_ins({**got, 2: stand[2]}, states, 10.0) == {}
    assert lost_list_stand_ins(got, {}, 10.0) == {}
