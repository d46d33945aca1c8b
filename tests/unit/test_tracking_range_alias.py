"""Issue 14: false confirmed tracks in the default mission were range aliases of s1 (seen at 20 dB
beyond the 624.6 m unambiguous range, folded by n x 624.6 m, and fitting an object n x 624.6 m
nearer on the same line of sight). A track is confirmed only on a fix that is not range-ambiguous."""

import numpy as np
import pytest

from companion.fusion.absolute import absolute_model
from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig
from companion.pipeline.track_labelfree import LabelFreeConfig, TrackerMemory, track_labelfree
from companion.tracking.associate import AssociationConfig, initiate, range_ambiguous
from companion.tracking.records import DetectionList, Scan

CFG = DmrsConfig.paper_table1()
R = CFG.max_range_m
VR, VV = range_rate_crlb(CFG, 20.0)
# the default JSBSim mission, seed 0 (world record), at t = 270 s and 320 s: the formation in its
# second turn, s1 (east at 3 m/s) 1074 m / 1751 m away: seen folded at 449 m / 502 m
GEOM = {
    270: (np.array([[-1275.72, 1252.01, 100.0], [-1252.91, 1246.31, 101.5], [-1240.45, 1266.25, 98.5],
                    [-1255.56, 1284.28, 101.5], [-1277.35, 1275.47, 98.5]]),
          np.array([[-18.7, -16.6, 0.0], [-18.5, -15.81, 0.0], [-19.2, -15.38, 0.0], [-19.83, -15.91, 0.0],
                    [-19.52, -16.67, 0.0]]), np.array([-200.0, 1432.7, 100.4])),
    320: (np.array([[-1245.06, 154.66, 100.0], [-1243.41, 178.11, 101.5], [-1265.23, 186.92, 98.5],
                    [-1280.34, 168.91, 101.5], [-1267.88, 148.97, 98.5]]),
          np.array([[19.6, -15.54, 0.0], [18.79, -15.47, 0.0], [18.48, -16.24, 0.0], [19.1, -16.76, 0.0],
                    [19.81, -16.32, 0.0]]), np.array([-50.0, 1432.7, 100.4])),
}
XV = np.array([3.0, 0.0, 0.0])


def _lists(t, U0, Ud, x0, rng, dt=0.0):
    U = U0 + Ud * dt
    x = x0 + XV * dt
    h = absolute_model(x, XV, U, Ud)
    r = np.mod(h[:5], R)
    return [DetectionList(i + 1, t, U[i], Ud[i], [r[i] + rng.normal() * np.sqrt(VR)], [h[5 + i] + rng.normal() * np.sqrt(VV)],
                          [VR], [VV], [20.0], [False]) for i in range(5)]


@pytest.mark.parametrize("t, folds", [(270, 1), (320, 2)])
def test_a_folded_far_obstacle_fits_nearer_but_is_range_ambiguous(t, folds):
    rng = np.random.default_rng(1)
    U, Ud, x0 = GEOM[t]
    sc = Scan.from_lists(_lists(0.0, U, Ud, x0, rng), 0.0)
    cands, _ = initiate(sc, np.ones(len(sc), bool), AssociationConfig())
    assert len(cands) == 1                                           # the ghost passes the chi-square test
    err = np.linalg.norm(cands[0].estimate.position_enu_m - x0)
    assert abs(err - folds * R) < 5.0, err                           # n R nearer on the line of sight
    assert range_ambiguous(sc, list(cands[0].detections), R, estimate=cands[0].estimate)
    assert not range_ambiguous(sc, list(cands[0].detections), float("inf"))


@pytest.mark.parametrize("t", [270, 320])
@pytest.mark.parametrize("dist_m", [150.0, 244.0, 400.0, 600.0])
def test_a_real_obstacle_inside_the_region_is_not_range_ambiguous(t, dist_m):
    rng = np.random.default_rng(2)
    U, Ud, far = GEOM[t]
    c = U.mean(axis=0)
    x0 = c + dist_m * (far - c) / np.linalg.norm(far - c)            # the same line of sight, inside the region
    sc = Scan.from_lists(_lists(0.0, U, Ud, x0, rng), 0.0)
    cands, _ = initiate(sc, np.ones(len(sc), bool), AssociationConfig())
    assert len(cands) == 1 and np.linalg.norm(cands[0].estimate.position_enu_m - x0) < 1.0
    assert not range_ambiguous(sc, list(cands[0].detections), R, estimate=cands[0].estimate)


def _fly(t, x0, n=8):
    cfg = LabelFreeConfig.from_sensing.__func__(LabelFreeConfig, type("S", (), {"track_timeout_s": 5.0, "period_s": 1.0,
                                                                                 "track_max_eps_p_m": 100.0,
                                                                                 "accel_var_m2ps4": 1.0})(), R)
    mem, ev = TrackerMemory(), []
    rng = np.random.default_rng(3)
    U, Ud, _ = GEOM[t]
    for k in range(n):
        res = track_labelfree(_lists(float(k), U, Ud, x0, rng, dt=float(k)), mem, float(k), cfg, 1)
        mem, ev = res.memory, ev + list(res.events)
    return mem, ev


def test_the_tracker_never_confirms_the_alias_and_confirms_the_real_obstacle():
    U, _, far = GEOM[270]
    mem, ev = _fly(270, far)
    assert not [e for e in ev if e.kind == "track-confirmed"], ev
    assert [e for e in ev if e.kind == "track-tentative"]            # it was seen, held tentative
    c = U.mean(axis=0)
    mem, ev = _fly(270, c + 300.0 * (far - c) / np.linalg.norm(far - c))
    assert [e.time_s for e in ev if e.kind == "track-confirmed"] == [2.0], ev   # 3 of 4 as before
