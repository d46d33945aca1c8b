"""Label-free tracking cores (issue 14): friend gating, cross-sensor association with ghost
rejection, M-of-N track management, GOSPA, the detection-list records. Synthetic measurements
drawn at the CRLB (fixed seeds), no echo synthesis (that is tests/integration)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.fusion.absolute import absolute_model
from companion.isac.crlb import range_rate_crlb
from companion.records import ObstacleEstimate
from companion.tracking.associate import (AssociationConfig, assign_to_tracks, confirm_track_set, initiate,
                                          pair_gate, track_distances)
from companion.tracking.friends import FriendGate, friend_mask, predict_friend_measurements
from companion.tracking.gospa import gospa
from companion.tracking.records import Candidate, DetectionList, Scan
from companion.tracking.tracks import TrackerConfig, update_tracks

POS = np.array([[170, 10, 100], [150, -15, 101.5], [140, 20, 98.5], [130, -5, 101.5], [160, 30, 98.5]], float)
VEL = np.tile([25.0, 0.0, 0.0], (5, 1))
OBS = np.array([[400, 50, 110], [300, -80, 90], [500, 0, 112.0]])
OVEL = np.array([[-5, 0, 0], [0, 3, 0], [-10, 0, 1.0]])
RV, VV = (float(x) for x in range_rate_crlb(None, 20.0))


def _scan(obs=OBS, ovel=OVEL, friends=False, extra=(), seed=0, drop=()):
    """A scan of exact-model measurements plus CRLB noise; returns (scan, truth object per detection:
    obstacle index, -1 - friend row for friends, -99 for extras)."""
    rng = np.random.default_rng(seed)
    lists, truth = [], []
    fr, frd, _ = predict_friend_measurements(POS, VEL)
    for p in range(len(POS)):
        rows, tr = [], []
        for j in range(len(obs)):
            if (p, j) in drop:
                continue
            h = absolute_model(obs[j], ovel[j], POS[p:p + 1], VEL[p:p + 1])
            rows.append((h[0], h[1]))
            tr.append(j)
        if friends:
            for q in range(len(POS)):
                if q != p:
                    rows.append((fr[p, q], frd[p, q]))
                    tr.append(-1 - q)
        for (pp, r, v) in extra:
            if pp == p:
                rows.append((r, v))
                tr.append(-99)
        a = np.array(rows, dtype=float).reshape(-1, 2)
        a = a + rng.standard_normal(a.shape) * np.sqrt([RV, VV])
        k = len(a)
        lists.append(DetectionList(p + 1, 0.0, POS[p], VEL[p], a[:, 0], a[:, 1], np.full(k, RV), np.full(k, VV),
                                   np.full(k, 20.0), np.zeros(k, bool)))
        truth.extend(tr)
    return Scan.from_lists(lists[::-1]), np.array(truth)


def test_friend_prediction_is_the_monostatic_geometry():
    r, rd, _ = predict_friend_measurements(POS, VEL + np.arange(5)[:, None] * [0, 0.5, 0])
    assert np.isnan(r[0, 0]) and np.allclose(r, r.T, equal_nan=True)
    assert math.isclose(r[0, 1], float(np.linalg.norm(POS[1] - POS[0])), rel_tol=1e-12)
    # finite difference of the range along the relative motion
    v = VEL + np.arange(5)[:, None] * [0, 0.5, 0]
    dt = 1e-4
    r2 = np.linalg.norm((POS[2] + v[2] * dt) - (POS[0] + v[0] * dt))
    assert rd[0, 2] == pytest.approx((r2 - r[0, 2]) / dt, abs=1e-4)
    rf, _, _ = predict_friend_measurements(POS * 10, VEL, max_range_m=100.0)
    assert np.all((rf[~np.isnan(rf)] >= 0) & (rf[~np.isnan(rf)] < 100.0))


def test_friend_gate_removes_every_friend_and_keeps_obstacles():
    scan, truth = _scan(friends=True)
    is_f, who = friend_mask(scan, FriendGate())
    assert is_f.sum() == 20 and np.array_equal(is_f, truth < 0)
    fr, _, _ = predict_friend_measurements(POS, VEL)          # the named friend is at that range
    assert np.allclose(fr[scan.sensor[is_f], who[is_f]], scan.range_m[is_f], atol=0.02)
    # an obstacle 12 m above a friend (about its range in every map) but descending at 8 m/s is kept
    near, _ = _scan(obs=POS[1:2] + [0, 0, 12.0], ovel=VEL[1:2] + [0, 0, -8.0], friends=False)
    assert not friend_mask(near, FriendGate())[0].any()
    # the stated deviation: the same obstacle co-moving with the formation is masked (unresolved)
    co, _ = _scan(obs=POS[1:2] + [0, 0, 12.0], ovel=VEL[1:2], friends=False)
    assert friend_mask(co, FriendGate())[0][co.sensor != 1].all()


def test_initiation_groups_each_object_and_rejects_ghosts():
    scan, truth = _scan(seed=3)
    cands, left = initiate(scan, np.ones(len(scan), bool), AssociationConfig(min_detections=4))
    assert len(cands) == 3 and not left.any()
    for c in cands:
        objs = set(truth[list(c.detections)])
        assert len(objs) == 1 and len(c.detections) == 5
        j = objs.pop()
        err = np.linalg.norm(c.estimate.position_enu_m - OBS[j])
        sig = math.sqrt(np.trace(c.estimate.covariance[:3, :3]))
        assert err < 5 * sig + 0.05, (err, sig)


def test_ghosts_of_mixed_detections_fail_the_chi_square():
    # two obstacles at nearly the same range from every sensor: the pairwise gates pass mixes,
    # the fix's chi-square does not; each candidate holds one object only
    obs = np.array([[420, 40, 105], [420, -30, 96.0]])
    ovel = np.array([[-5, 0, 0], [-4, 1, 0.0]])
    scan, truth = _scan(obs=obs, ovel=ovel, seed=5)
    cands, _ = initiate(scan, np.ones(len(scan), bool), AssociationConfig(min_detections=4))
    assert len(cands) == 2
    assert all(len(set(truth[list(c.detections)])) == 1 for c in cands)
    # a lone false alarm on one sensor never forms an object
    scan, truth = _scan(obs=obs[:0], ovel=ovel[:0], extra=[(0, 250.0, -3.0), (1, 251.0, -3.0)], seed=1)
    assert initiate(scan, np.ones(len(scan), bool), AssociationConfig())[0] == []


def test_pair_gate_is_the_triangle_inequality():
    scan, truth = _scan(seed=2)
    seed = int(np.flatnonzero((scan.sensor == 0) & (truth == 0))[0])
    others = np.flatnonzero(scan.sensor != 0)
    ok = pair_gate(scan, seed, others)
    assert ok[truth[others] == 0].all()                   # the true partners always pass


def test_track_gate_takes_the_tracks_detections_per_sensor():
    scan, truth = _scan(friends=True, seed=4)
    hyps = [[(np.concatenate([OBS[j], OVEL[j]]), np.eye(6) * 0.25)] for j in range(3)]
    d2 = track_distances(scan, hyps, 0.0)
    sets = assign_to_tracks(d2, scan.sensor)
    for j in range(3):
        assert sorted(truth[sets[j]]) == [j] * 5
        assert len(set(scan.sensor[sets[j]])) == 5
    est = ObstacleEstimate(0.0, OBS[0], OVEL[0], np.eye(6) * 0.25)
    c = confirm_track_set(scan, sets[0], est, 7)
    assert c is not None and c.track_id == 7 and np.linalg.norm(c.estimate.position_enu_m - OBS[0]) < 0.5


def _cand(t=0.0):
    return Candidate((0, 1, 2, 3), ObstacleEstimate(t, [1.0, 2, 3], [0.0, 0, 0], np.eye(6) * 0.01), 1.0)


def test_m_of_n_confirmation_and_deletion():
    cfg = TrackerConfig(m_confirm=3, n_confirm=4, k_delete=2, max_eps_p_m=100.0)
    tracks, ev, nid = update_tracks((), {}, [_cand()], 0.0, cfg, 1)
    assert [e.kind for e in ev] == ["track-tentative"] and tracks[0].track_id == 1 and nid == 2
    seq = [False, True, True]                                 # hits 1, 0, 1, 1 -> confirmed at the 4th
    kinds = []
    for i, hit in enumerate(seq, start=1):
        tracks, ev, nid = update_tracks(tracks, {1: _cand(i)} if hit else {}, [], float(i), cfg, nid)
        kinds += [e.kind for e in ev]
        assert tracks[0].status == ("confirmed" if i == 3 else "tentative")
    assert kinds == ["track-confirmed"]
    for i in (4, 5):                                          # k_delete = 2 consecutive misses
        tracks, ev, nid = update_tracks(tracks, {}, [], float(i), cfg, nid)
    assert tracks == () and ev[0].kind == "track-deleted" and ev[0].reason == "misses"
    # 1, 0, 0: three of four is no longer possible -> deleted at the third update
    tracks, _, nid = update_tracks((), {}, [_cand()], 0.0, cfg, 1)
    tracks, ev, _ = update_tracks(tracks, {}, [], 1.0, cfg, nid)
    assert tracks and not ev
    tracks, ev, _ = update_tracks(tracks, {}, [], 2.0, cfg, nid)
    assert tracks == () and ev[0].reason == "m-of-n"


def test_uncertain_track_is_deleted_and_mirror_is_carried():
    cfg = TrackerConfig(m_confirm=1, n_confirm=1, k_delete=100, max_eps_p_m=1.0, accel_var_m2ps4=1.0)
    c = Candidate((0,), ObstacleEstimate(0.0, [100.0, 0, 10], [1.0, 0, 0], np.eye(6) * 0.01, status="ambiguous"),
                  1.0, -1, np.array([100.0, 0, -10, 1, 0, 0]))
    tracks, ev, nid = update_tracks((), {}, [c], 0.0, cfg, 1)
    assert tracks[0].status == "confirmed" and tracks[0].mirror_state is not None
    tracks, ev, _ = update_tracks(tracks, {}, [], 0.5, cfg, nid)
    assert tracks[0].mirror_state[0] == pytest.approx(100.5)   # predicted along (eq. 17)
    tracks, ev, _ = update_tracks(tracks, {}, [], 3.0, cfg, nid)
    assert tracks == () and ev[0].reason == "uncertain"


def test_gospa_hand_computed():
    truth = [[0, 0, 0], [10, 0, 0]]
    est = [[1, 0, 0], [30, 0, 0]]
    r = gospa(truth, est, c=5.0, p=2.0)
    # (0, 0) assigned at d = 1; truth 1 missed, estimate 1 false: (1 + 25/2 * 2)^(1/2)
    assert r.distance == pytest.approx(math.sqrt(26.0))
    assert (r.n_missed, r.n_false, r.assignment) == (1, 1, ((0, 0),))
    assert gospa([], [], 5.0).distance == 0.0
    assert gospa([[0, 0, 0]], [], c=4.0, p=1.0).distance == pytest.approx(2.0)
    with pytest.raises(ValueError):
        gospa(truth, est, c=0.0)


def test_detection_list_validation_and_scan_order():
    with pytest.raises(ValueError):
        DetectionList(1, 0.0, [0, 0, 0], [0, 0, 0], [1.0], [0.0], [0.0], [1.0], [10.0], [False])
    scan, _ = _scan()
    assert list(scan.uav_ids) == [1, 2, 3, 4, 5] and len(scan) == 15
    assert np.all(np.diff(scan.sensor) >= 0)


def test_detection_list_wire_round_trip_and_rejections():
    from companion.tracking.wire import decode_detections, encode_detections

    scan_lists = _scan()[0]
    d = DetectionList(3, 12.5, [1.0, 2, 3], [25.0, 0, 0.5], [10.0, 600.0], [-3.0, 1.5], [1e-5, 2e-5],
                      [3e-5, 4e-5], [20.0, -5.0], [False, True])
    b = encode_detections(d)
    e = decode_detections(b)
    assert e.uav_id == 3 and e.time_s == 12.5 and len(e) == 2
    for name in ("sensor_position_enu_m", "sensor_velocity_enu_mps", "range_m", "range_rate_mps",
                 "range_var_m2", "range_rate_var_m2ps2", "snr_db", "possibly_aliased"):
        assert np.array_equal(getattr(d, name), getattr(e, name)), name
    empty = DetectionList(1, 0.0, [0, 0, 0], [0, 0, 0], [], [], [], [], [], [])
    assert len(decode_detections(encode_detections(empty))) == 0
    with pytest.raises(ValueError):
        decode_detections(b[:-1])                             # truncated
    bad = bytearray(b)
    bad[-1] = 7                                               # flag not 0/1
    with pytest.raises(ValueError):
        decode_detections(bytes(bad))
    bad = bytearray(b)
    bad[-9 - 8 * 4:-9 - 8 * 3] = np.float64(np.nan).tobytes()  # NaN range of the last row
    with pytest.raises(ValueError):
        decode_detections(bytes(bad))
    assert len(scan_lists) == 15


def test_a_birth_on_a_track_without_update_updates_it():
    from companion.pipeline.track_labelfree import merge_births
    from companion.tracking.records import TrackState

    est = ObstacleEstimate(0.0, [100.0, 0, 0], [0.0, 0, 0], np.eye(6) * 1.0)
    tr = TrackState(4, "confirmed", est, 0.0, 0.0, (True,))
    near = Candidate((1, 2, 3, 4), ObstacleEstimate(0.0, [101.0, 0, 0], [0.0, 0, 0], np.eye(6) * 1.0), 1.0)
    far = Candidate((5, 6, 7, 8), ObstacleEstimate(0.0, [110.0, 0, 0], [0.0, 0, 0], np.eye(6) * 1.0), 1.0)
    updates: dict = {}
    rest = merge_births([near, far], [tr], updates)
    assert rest == [far] and updates[4].track_id == 4 and updates[4].detections == near.detections
    updates = {4: far}                                       # already updated: a second object stays a birth
    assert merge_births([near], [tr], updates) == [near]
