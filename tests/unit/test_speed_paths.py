"""Issue 14 speed paths equal what they replace: the array entry of the fusion, the closed-form
track gate, the assignment shortcut, the CFAR local-maximum rule at the crossings, the factorised
phasors and the cached prediction noise (fixed seeds)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from companion.fusion.bench_models import S_OBS, SD_OBS, _reports, formation
from companion.fusion.fuse import fuse_arrays, fuse_reports, reports_to_absolute
from companion.fusion.obstacle import accel_covariance, predict
from companion.isac.cfar import local_max, local_max_at
from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import _plan
from companion.isac.multi_fit import _phasors, cis
from companion.records import ObstacleEstimate
from companion.tracking.associate import assign_to_tracks, predicted_measurements, track_distances
from companion.tracking.records import Scan

RV, VV = (float(x) for x in range_rate_crlb(None, 20.0))


@pytest.mark.parametrize("model", ["difference", "absolute"])
@pytest.mark.parametrize("flatness", [0.0, 0.05, 0.4])
def test_fuse_arrays_equals_fuse_reports(model, flatness):
    rng = np.random.default_rng(5)
    u, ud = formation(flatness)
    pc = np.diag([4.0] * 3 + [1.0] * 3)
    for with_prior in (False, True):
        reps = _reports(u, ud, RV, VV, rng)
        prior = ObstacleEstimate(0.0, S_OBS + 0.5, SD_OBS, pc) if with_prior else None
        a, da = fuse_reports(reps, prior, model=model)
        _, U, Ud, r, rd, rv, vv = reports_to_absolute(reps)
        b, db = fuse_arrays(U, Ud, r, rd, rv, vv, prior, time_s=0.0, model=model)
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.covariance, b.covariance)
        assert (a.status, a.method, da.reason) == (b.status, b.method, db.reason)


def test_fuse_arrays_checks_model_and_method():
    u, ud = formation(0.0)
    z = np.ones(5)
    with pytest.raises(ValueError, match="model"):
        fuse_arrays(u, ud, 200 * z, z, RV * z, VV * z, time_s=0.0, model="bistatic")
    with pytest.raises(ValueError, match="difference-model method"):
        fuse_arrays(u, ud, 200 * z, z, RV * z, VV * z, time_s=0.0, model="absolute", method="twls")


def _random_scan(rng, p=5, k_per=4):
    pos = rng.normal(0, 20, (p, 3)) + [0, 0, 100]
    vel = np.tile([25.0, 0, 0], (p, 1))
    k = p * k_per
    return Scan(0.0, np.arange(1, p + 1), pos, vel, np.repeat(np.arange(p), k_per), rng.uniform(200, 500, k),
                rng.uniform(-30, 30, k), rng.uniform(1e-5, 1e-2, k), rng.uniform(1e-5, 1e-2, k),
                rng.uniform(0, 30, k), np.zeros(k, bool))


def test_track_gate_closed_form_equals_solve():
    rng = np.random.default_rng(11)
    scan = _random_scan(rng)
    hyps = []
    for _ in range(4):
        a = rng.normal(size=(6, 6))
        hyps.append([(np.r_[rng.uniform(200, 400, 3), rng.normal(0, 5, 3)], a @ a.T * 0.1 + 0.01 * np.eye(6))])
    got = track_distances(scan, hyps, nav_pos_var_m2=0.01)
    z = np.stack([scan.range_m, scan.range_rate_mps], axis=1)
    R = np.zeros((len(scan), 2, 2))
    R[:, 0, 0], R[:, 1, 1] = scan.range_var_m2, scan.range_rate_var_m2ps2
    for t, ((x, P),) in enumerate(hyps):
        zp, S0 = predicted_measurements(x, P, scan.position_enu_m, scan.velocity_enu_mps, 0.01)
        nu = z - zp[scan.sensor]
        want = np.einsum("ki,ki->k", nu, np.linalg.solve(S0[scan.sensor] + R, nu[..., None])[..., 0])
        np.testing.assert_allclose(got[t], want, rtol=1e-9)


def test_assignment_shortcut_equals_hungarian():
    rng = np.random.default_rng(3)
    gate = 13.82
    for _ in range(200):
        n_t, k = rng.integers(1, 5), rng.integers(1, 12)
        d2 = np.where(rng.random((n_t, k)) < 0.3, rng.uniform(0, gate, (n_t, k)), 1e3)
        sensor = rng.integers(0, 3, k)
        got = assign_to_tracks(d2, sensor, gate)
        want = [[] for _ in range(n_t)]
        for p in np.unique(sensor):
            cols = np.flatnonzero(sensor == p)
            sub = d2[:, cols]
            if not np.any(sub <= gate):
                continue
            rows, cc = linear_sum_assignment(np.where(sub <= gate, sub, 1e9))
            for t, c in zip(rows, cc):
                if sub[t, c] <= gate:
                    want[t].append(int(cols[c]))
        assert [sorted(x) for x in got] == [sorted(x) for x in want]


def test_local_max_at_equals_local_max():
    rng = np.random.default_rng(0)
    p = rng.exponential(size=(3, 82, 256)).astype(np.float32)
    p[0, 0, 0], p[1, 81, 255], p[2, 40, 0] = 50.0, 60.0, 70.0        # edges: rate cut, range circular
    m = local_max(p)
    idx = np.nonzero(np.ones(p.shape, bool))
    np.testing.assert_array_equal(local_max_at(p, *idx).reshape(p.shape), m)


def test_factorised_phasors_equal_direct_exponentials():
    plan = _plan(DmrsConfig.paper_table1(), "physical", 2, 2)
    pa, pb = _phasors(plan)
    assert pa.factored and pb.factored
    x = np.random.default_rng(1).uniform(-700.0, 700.0, 50)
    np.testing.assert_allclose(cis(x, pa), np.exp(1j * x[:, None] * plan.a_c), rtol=0, atol=1e-12)
    np.testing.assert_allclose(cis(x, pb), np.exp(1j * x[:, None] * plan.b_c), rtol=0, atol=1e-12)


def test_predict_cached_scalar_noise_equals_validated():
    x, c = np.r_[1.0, 2, 3, 4, 5, 6], np.eye(6)
    o1, c1 = predict(x, c, 0.7, 2.5)
    o2, c2 = predict(x, c, 0.7, np.array(2.5))                     # the uncached validated path
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(accel_covariance(2.5), 2.5 * np.eye(3))
    with pytest.raises(ValueError):
        predict(x, c, 0.7, float("nan"))
