"""Ground-clutter Doppler band (companion.tracking.clutter): the interval is exactly the set of range
rates of stationary ground points, and the association's seed gate only removes in-band seeds."""

import numpy as np

from companion.tracking.associate import AssociationConfig, initiate
from companion.tracking.clutter import ground_rate_band, in_ground_band
from companion.tracking.records import DetectionList, Scan


def test_band_is_the_range_rates_of_stationary_ground_points():
    rng = np.random.default_rng(3)
    u = np.array([10.0, -5.0, 100.0])
    v = np.array([24.0, 6.0, -1.5])
    for r in (101.0, 150.0, 400.0, 1200.0):
        lo, hi = ground_rate_band(u[None], v[None], np.array([r]))
        a = rng.uniform(0, 2 * np.pi, 20000)
        rho = np.sqrt(r * r - 100.0**2)
        g = np.stack([u[0] + rho * np.cos(a), u[1] + rho * np.sin(a), np.zeros_like(a)], axis=1)
        los = (g - u) / r
        rd = -(los @ v)                               # d|g - u|/dt, g stationary
        np.testing.assert_allclose(np.linalg.norm(g - u, axis=1), r, rtol=1e-12)
        assert lo[0] - 1e-9 <= rd.min() and rd.max() <= hi[0] + 1e-9
        assert rd.min() - lo[0] < 1e-3 * (hi[0] - lo[0]) and hi[0] - rd.max() < 1e-3 * (hi[0] - lo[0])
    lo, hi = ground_rate_band(u[None], v[None], np.array([80.0]))   # shorter than the height: no ground
    assert np.isnan(lo[0]) and np.isnan(hi[0])


def _list(uid, pos, vel, r, rd):
    n = len(r)
    return DetectionList(uid, 0.0, np.asarray(pos, float), np.asarray(vel, float), np.asarray(r, float),
                         np.asarray(rd, float), np.full(n, 1e-4), np.full(n, 1e-4), np.full(n, 10.0), np.zeros(n, bool))


def test_in_band_and_the_seed_gate():
    pos = np.array([[0.0, 0.0, 100.0], [0.0, 20.0, 101.5], [0.0, -20.0, 98.5], [-20.0, 0.0, 101.5], [20.0, 0.0, 98.5]])
    vel = np.tile([25.0, 0.0, 0.0], (5, 1))
    # a head-on obstacle 300 m ahead at the formation's height, closing at 28 m/s: out of the band
    # (|rdot| <= 25 rho < 28); a ground patch under sensor 0 at 150 m: in it
    obs = np.array([300.0, 0.0, 100.0]), np.array([-3.0, 0.0, 0.0])
    lists = []
    for i, (p, w) in enumerate(zip(pos, vel)):
        d = obs[0] - p
        r = np.linalg.norm(d)
        lists.append(_list(i + 1, p, w, [r, 150.0], [d @ (obs[1] - w) / r, -10.0]))
    scan = Scan.from_lists(lists, 0.0)
    band = in_ground_band(scan)
    assert not band[::2].any() and band[1::2].all(), band
    # the seed gate leaves the obstacle's initiation as it was; in-band detections seed nothing
    out0, _ = initiate(scan, np.ones(len(scan), bool), AssociationConfig())
    out1, _ = initiate(scan, np.ones(len(scan), bool), AssociationConfig(ground_seed_gate=True))
    assert len(out1) == 1 and [c.detections for c in out1] == [c.detections for c in out0][:1]
    np.testing.assert_allclose(out1[0].estimate.position_enu_m, obs[0], atol=0.05)
    only_ground, _ = initiate(scan.subset(band), np.ones(int(band.sum()), bool), AssociationConfig(ground_seed_gate=True))
    assert only_ground == []
