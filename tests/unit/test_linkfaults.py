"""Issue 8 wiring (pure): link names in the scenario, per-link seeds, chains, and the failsafes'
predictions (VFTs with the leader's last motion, constant-velocity states, eq. 17 tracks)."""

import math

import numpy as np
import pytest

from companion.failsafe import (
    FailsafeSpec,
    leader_turn_rate,
    predict_tracks,
    propagate_state,
    propagate_targets,
)
from companion.faults import LinkChannel, LinkImpairment
from companion.linkfaults import (
    ChainChannel,
    ReceiveFaults,
    check_link_names,
    link_rng,
    make_channel,
    mavlink_channels,
    mavlink_impairment,
    zenoh_chain,
)
from companion.scenario import SCENARIO_DIR, load_scenario, loads_scenario

BASE = (SCENARIO_DIR / "fixedwing.toml").read_text()


def test_scenario_links_and_failsafe_tables():
    s = loads_scenario(BASE + """
[links.mavlink.uav3]
loss_prob = 0.2
[links.zenoh.states]
loss_prob = 0.3
[links.node.muav]
blackout_windows_s = [[30.0, 40.0]]
[failsafe]
guided_timeout_s = 1.5
vft_hold_s = 20.0
""")
    assert set(s.link_impairments) == {"mavlink.uav3", "zenoh.states", "node.muav"}
    assert s.failsafe.guided_timeout_s == 1.5 and s.failsafe.vft_hold_s == 20.0
    assert load_scenario("fixedwing").links == () and load_scenario("fixedwing").failsafe == FailsafeSpec()
    for bad, what in (("[links.zenoh.echo]\nloss_prob = 0.1\n", "zenoh.echo"),
                      ("[links.radio]\nloss_prob = 0.1\n", "radio"),
                      ("[links.mavlink]\nloss_prob = 1.5\n", "loss_prob"),
                      ("[failsafe]\nvft_hold_s = -1.0\n", "vft_hold_s"),
                      ("[failsafe]\nhold = 1.0\n", "hold"),
                      ("[failsafe]\nguided_timeout_s = 0.01\n", "guided_timeout_s"),
                      ("[failsafe]\nvft_hold_s = 1.0\nmuav_timeout_s = 2.0\n", "vft_hold_s")):
        with pytest.raises(ValueError, match=what):
            loads_scenario(BASE + bad)


def test_link_name_resolution():
    imp = {n: LinkImpairment(loss_prob=p) for n, p in (("mavlink.uav3.to_autopilot", 0.1), ("mavlink.uav3", 0.2),
                                                        ("mavlink.to_companion", 0.3))}
    check_link_names(imp)
    assert mavlink_impairment(imp, 3, "to_autopilot").loss_prob == 0.1
    assert mavlink_impairment(imp, 3, "to_companion").loss_prob == 0.2
    assert mavlink_impairment(imp, 2, "to_companion").loss_prob == 0.3
    assert mavlink_impairment(imp, 2, "to_autopilot") is None
    with pytest.raises(ValueError, match="mixed"):
        check_link_names({"mavlink": LinkImpairment(loss_prob=0.1), "mavlink.uav2": LinkImpairment(loss_prob=0.1)})
    z = {"zenoh.all": LinkImpairment(loss_prob=0.3), "zenoh.vfts": LinkImpairment(loss_prob=0.1),
         "node.muav": LinkImpairment(blackout_windows_s=((1.0, 2.0),))}
    assert [n for n, _ in zenoh_chain(z, "vfts", "muav", "uav2")] == ["zenoh.vfts", "node.muav"]
    assert [n for n, _ in zenoh_chain(z, "states", "uav2", "uav3")] == ["zenoh.all"]
    assert zenoh_chain({"node.uav4": LinkImpairment()}, "states", "uav2", "uav4") == []    # perfect: dropped
    assert not ReceiveFaults({"mavlink": LinkImpairment(loss_prob=0.2)}, 0, "muav").active
    rf = ReceiveFaults(z, 0, "uav2")
    assert rf.active and rf.channel("vfts", "muav") is rf.channel("vfts", "muav")
    assert rf.channel("reports", "uav3") is not None and mavlink_channels({}, 0, 1) == (None, None)


def test_link_seeds_are_per_link_and_reproducible():
    a = link_rng(7, "zenoh.states", "uav2", "muav").random(5)
    np.testing.assert_array_equal(a, link_rng(7, "zenoh.states", "uav2", "muav").random(5))
    for other in (link_rng(8, "zenoh.states", "uav2", "muav"), link_rng(7, "zenoh.states", "uav3", "muav"),
                  link_rng(7, "zenoh.states", "uav2", "uav1"), link_rng(7, "zenoh.reports", "uav2", "muav"),
                  link_rng(7, "mavlink.to_autopilot", "uav2", "uav2")):
        assert not np.array_equal(a, other.random(5))
    # a channel built later gives the same pattern (no dependence on construction order)
    imp = [("zenoh.all", LinkImpairment(loss_prob=0.3))]
    ch1 = make_channel(imp, 7, "zenoh.states", "uav2", "muav", "x")
    make_channel(imp, 7, "zenoh.states", "uav3", "muav", "y")
    ch2 = make_channel(imp, 7, "zenoh.states", "uav2", "muav", "x")
    for c in (ch1, ch2):
        for k in range(200):
            c.submit(k * 0.5, b"p%d" % k)
    assert [e.seq for e in ch1.drain_events()] == [e.seq for e in ch2.drain_events()]


def test_chain_in_series_compounds_loss_and_partitions(rng):
    n, p1, p2 = 20000, 0.3, 0.2
    ch = ChainChannel([LinkChannel(LinkImpairment(loss_prob=p1), np.random.default_rng(rng.integers(2**32))),
                       LinkChannel(LinkImpairment(loss_prob=p2, blackout_windows_s=((100.0, 200.0),)),
                                   np.random.default_rng(rng.integers(2**32)))])
    got = 0
    for k in range(n):
        t = k * 0.05
        ch.submit(t, b"x")
        out = ch.poll(t)
        assert not (out and 100.0 <= t < 200.0)      # nothing crosses the window
        got += len(out)
    n_eff = n - 2000                                 # 2000 packets were sent inside the 100 s window
    p = 1 - (1 - p1) * (1 - p2)
    assert abs((n_eff - got) / n_eff - p) < 3 * math.sqrt(p * (1 - p) / n_eff)
    assert ch.next_due_s() is None


def _turn_scenario():
    return load_scenario("fixedwing")


def test_propagated_vfts_follow_a_coordinated_turn():
    from sitl.mission.runner import nominal_targets

    scn = _turn_scenario()            # leader: 60 s straight east, then a 2 deg/s left turn
    path = scn.leader.path(200.0)
    a, b = nominal_targets(scn, path, 80.0), nominal_targets(scn, path, 80.5)
    w = leader_turn_rate(a, b)
    assert w == pytest.approx(math.radians(2.0), rel=1e-3)
    for tau in (1.0, 5.0, 10.0):
        p = propagate_targets(b, 80.5 + tau, w, scn.orientation)
        truth = nominal_targets(scn, path, 80.5 + tau)
        np.testing.assert_allclose(p.targets_enu_m, truth.targets_enu_m, atol=0.05)     # m, after tau s
        np.testing.assert_allclose(p.leader_velocity_enu_mps, truth.leader_velocity_enu_mps, atol=1e-3)
    # straight flight: every VFT moves with the leader's velocity
    s0 = nominal_targets(scn, path, 10.0)
    p = propagate_targets(s0, 14.0, 0.0, scn.orientation)
    np.testing.assert_allclose(p.targets_enu_m, s0.targets_enu_m + 4.0 * s0.leader_velocity_enu_mps, atol=1e-9)
    assert p.reason.endswith("+held")
    with pytest.raises(ValueError, match="before"):
        propagate_targets(s0, 9.0)


def test_propagated_state_and_tracks():
    from companion.records import ObstacleEstimate
    from sitl.mission.runner import Track

    np.testing.assert_allclose(propagate_state([1.0, 2.0, 3.0], [2.0, 0.0, -1.0], 1.5), [4.0, 2.0, 1.5])
    est = ObstacleEstimate(time_s=10.0, position_enu_m=np.array([0.0, 0.0, 100.0]),
                           velocity_enu_mps=np.array([3.0, 0.0, 0.0]), covariance=np.eye(6) * 0.01,
                           status="ok", method="twls", n_sensors=5)
    tr = (Track(0, est, 10.0),)
    out2, out8 = predict_tracks(tr, 12.0, 1.0), predict_tracks(tr, 18.0, 1.0)
    np.testing.assert_allclose(out2[0].estimate.position_enu_m, [6.0, 0.0, 100.0], atol=1e-9)   # eq. (17)
    tr2, tr8 = np.trace(out2[0].estimate.covariance), np.trace(out8[0].estimate.covariance)
    assert 0.06 < tr2 < tr8                          # the covariance grows with the age
    assert out2[0].last_fix_s == 10.0 and out2[0].estimate.status == "predicted"


def test_retarget_to_the_planned_leader_matches_the_nominal_vfts_through_a_turn_entry():
    """failsafe.vft_hold_reference = "planned": held VFTs moved with the planned leader state equal the
    eq. (10)-(12) VFTs the MUAV would have sent (fixedwing racetrack, 10 s across the turn entry at
    60 s), while the last-motion propagation drifts off; and it agrees with propagate_targets when
    the leader state is the one propagate_targets predicts."""
    import numpy as np

    from companion.failsafe import FailsafeSpec, propagate_targets, retarget_to_leader
    from companion.scenario import load_scenario
    from sitl.mission.runner import nominal_targets

    scn = load_scenario("fixedwing")
    path = scn.leader.path(120.0)
    held = nominal_targets(scn, path, 55.0)
    want = nominal_targets(scn, path, 65.0)
    got = retarget_to_leader(held, 65.0, path.position(65.0), path.velocity(65.0), scn.orientation)
    assert np.max(np.abs(got.targets_enu_m - want.targets_enu_m)) < 1e-6          # m
    drift = propagate_targets(held, 65.0, 0.0, scn.orientation)                    # straight on: misses the turn
    assert np.max(np.linalg.norm(drift.targets_enu_m - want.targets_enu_m, axis=1)) > 5.0
    pred = propagate_targets(held, 63.0, 0.03, scn.orientation)
    same = retarget_to_leader(held, 63.0, pred.leader_position_enu_m, pred.leader_velocity_enu_mps, scn.orientation)
    assert np.max(np.abs(same.targets_enu_m - pred.targets_enu_m)) < 1e-9
    with pytest.raises(ValueError, match="vft_hold_reference"):
        FailsafeSpec(vft_hold_reference="guess")
    with pytest.raises(ValueError, match="finite"):
        retarget_to_leader(held, 65.0, [np.nan, 0, 0], [25.0, 0, 0])
