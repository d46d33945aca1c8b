"""Pure parts of the mission processes: cycle inbox, referee geometry, echo synthesis per UAV,
scenario overrides of the launcher."""

import argparse
import threading
import time

import numpy as np
import pytest

from companion.isac.dmrs import DmrsConfig
from companion.mesh.inbox import CycleInbox
from companion.scenario import load_scenario, prepare_scenario
from sitl.scene import ObstacleTruth, formation_echoes
from sitl.referee import segment_min_distance


def test_inbox_completes_when_expected_senders_delivered_and_when_one_leaves():
    box = CycleInbox()
    want = {1, 2, 3}
    threading.Timer(0.05, lambda: [box.put("state", 4, u, u) for u in (1, 2)]).start()
    got, ok = box.wait("state", 4, lambda: set(want), 0.3)
    assert not ok and set(got) == {1, 2}

    def leave():
        want.discard(3)
        box.wake()

    threading.Timer(0.05, leave).start()
    t0 = time.monotonic()
    got, ok = box.wait("state", 4, lambda: set(want), 5.0)
    assert ok and set(got) == {1, 2} and time.monotonic() - t0 < 4.0
    box.forget_before(5)
    box.put("state", 4, 1, 1)            # late message of a forgotten cycle
    assert box.late == 1 and box.get("state", 4) == {}


def test_segment_min_distance_closed_forms():
    d0 = np.array([[-10.0, 1.0, 0.0], [5.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    d1 = np.array([[10.0, 1.0, 0.0], [6.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    np.testing.assert_allclose(segment_min_distance(d0, d1), [1.0, 5.0, 5.0], atol=1e-12)


def test_echoes_are_per_uav_and_deterministic_for_a_seed():
    scn = load_scenario("fixedwing")
    cfg = DmrsConfig.paper_table1()
    pos = np.array([[0.0, 0.0, 100.0], [10.0, 0.0, 100.0], [5000.0, 0.0, 100.0]])
    vel = np.array([[25.0, 0.0, 0.0]] * 3)
    obs = [ObstacleTruth(1, "o", np.array([200.0, 5.0, 100.0]), np.array([-3.0, 0.0, 0.0]), 1.0)]
    a = formation_echoes(scn, cfg, pos, vel, obs, np.random.default_rng([0, 7]))
    b = formation_echoes(scn, cfg, pos, vel, obs, np.random.default_rng([0, 7]))
    assert [x[0] for x in a] == [[1], [1], []]          # the far UAV is outside the unambiguous range
    assert a[0][1].shape == (1,) + cfg.channel_shape and a[0][1].dtype == np.complex64
    assert a[2][1].shape == (0,) + cfg.channel_shape
    for (_, x), (_, y) in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0][1], a[1][1])


def _args(**kw):
    d = dict(scenario="fixedwing", seed=None, duration=None, uavs=None, dt=None)
    d.update(kw)
    return argparse.Namespace(**d)


def test_prepare_scenario_overrides():
    s = prepare_scenario(_args(uavs=12, duration=30.0, dt=0.2, seed=4))
    assert len(s.uavs) == 12 and len(set(s.uav_ids)) == 12 and len(s.altitude_offsets_m) == 12
    assert s.duration_s == 30.0 and s.dt_s == 0.2 and s.seed == 4
    assert [o.name for o in s.obstacles] == ["s2"]       # s1 appears after 30 s
    pos = np.array([u.start_enu_m for u in s.uavs])
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(12) * 1e9
    assert d.min() > 10.0                                # copies do not start on top of each other
    s1 = prepare_scenario(_args(uavs=1))
    assert s1.uav_ids == (1,) and s1.muav_id == 1
    with pytest.raises(ValueError, match="--uavs"):
        prepare_scenario(_args(uavs=0))


def test_prepare_scenario_labels_override():
    assert prepare_scenario(_args()).sensing.labels == "truth-index"         # the default is unchanged
    s = prepare_scenario(_args(labels="label-free"))
    assert s.sensing.labels == "label-free" and s.sensing.snr_db == prepare_scenario(_args()).sensing.snr_db
