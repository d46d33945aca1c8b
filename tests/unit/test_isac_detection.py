"""Label-free detection (companion.isac.detection, companion.isac.cfar) on scene echoes."""

from __future__ import annotations

import numpy as np
import pytest

from companion.isac.block_fit import refine_blocks
from companion.isac.refine_jit import refine_compiled
from companion.isac.cfar import CfarConfig, ca_cfar_alpha, cfar_threshold
from companion.isac.crlb import range_rate_crlb
from companion.isac.detection import detect
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import _coarse_map, _plan, estimate
from companion.isac.multi_fit import _joint_refine_each
from companion.isac.snr import RadarEquationSnr
from sitl.echo import EchoOptions, channel_mean, folded_range_m, synthesize_channel, synthesize_scene
from sitl.tracking_bench import formation, obstacles

CFG = DmrsConfig.paper_table1()
#: 5-UAV cross formation at 100 m, flying east at 25 m/s (20 m spacing)
UP = np.array([[0, 0, 100.0], [20, 0, 100], [0, 20, 100], [-20, 0, 100], [0, -20, 100]])
UV = np.tile([25.0, 0.0, 0.0], (5, 1))


def _cyc(a, b, period=CFG.max_range_m):
    d = np.abs(np.asarray(a) - b) % period
    return np.minimum(d, period - d)


def test_ca_cfar_alpha_formula():
    # P(X > alpha/N sum of N exponentials) = (1 + alpha/N)^-N = Pfa exactly
    for n in (8, 64, 248):
        a = ca_cfar_alpha(n, 1e-4)
        assert (1.0 + a / n) ** (-n) == pytest.approx(1e-4, rel=1e-9)


def test_single_target_matches_estimator_and_crlb(rng):
    r, v = 234.5, -17.3
    z = synthesize_channel(r, v, CFG, 20.0, rng)
    d = detect(z[None])
    assert len(d) == 1
    est = estimate(z, CFG)
    det = d[0]
    assert det.sensor_index == 0 and not det.possibly_aliased
    var_r, var_v = range_rate_crlb(CFG, 20.0)
    assert abs(det.range_m - r) < 5 * np.sqrt(var_r)
    assert abs(det.range_rate_mps - v) < 5 * np.sqrt(var_v)
    # same ML as the single-target estimator (to a small fraction of the CRLB)
    assert abs(det.range_m - est.range_m) < 0.05 * np.sqrt(var_r)
    assert det.snr_db == pytest.approx(20.0, abs=0.5)
    assert det.range_var_m2 == pytest.approx(range_rate_crlb(CFG, det.snr_db)[0], rel=1e-9)


def _scene(seed, snr=None, **opt):
    op = np.array([[300.0, 10, 100], [450, -30, 110], [700, 0, 100]])
    snr = RadarEquationSnr.for_config(CFG) if snr is None else snr
    return synthesize_scene(UP, UV, op, np.zeros((3, 3)), np.random.default_rng(seed), snr_db=snr,
                            options=EchoOptions(**opt))


def test_formation_scene_every_reflector_once_no_ghosts():
    e = _scene(3)
    d = detect(e.channels)
    for p in range(5):
        got = d.for_sensor(p)
        ok = e.present[p]
        # distinct (folded range, rate) of the truth: friends at equal range merge
        truth = {(round(float(folded_range_m(r)), 1), round(float(v), 1))
                 for r, v in zip(e.range_m[p, ok], e.range_rate_mps[p, ok])}
        assert len(got) == len(truth), (p, got, truth)
        for r, v in truth:
            dist = [(_cyc(x.range_m, r), abs(x.range_rate_mps - v)) for x in got]
            assert min(dr + dv for dr, dv in dist) < 0.5, (p, r, v)
        # strong echoes are not flagged; a weak one may be (its 0.88 Doppler lobe at
        # 250 m/s is within the 3-sigma noise spread of the lobe test)
        assert not any(x.rate_alias for x in got if x.snr_db > 0.0)


def test_batched_equals_one_sensor_at_a_time():
    e = _scene(8)
    d = detect(e.channels)
    for p in (0, 2):
        one = detect(e.channels[p:p + 1])
        mine = d.for_sensor(p)
        assert len(one) == len(mine)
        np.testing.assert_allclose(sorted(one.range_m), sorted(x.range_m for x in mine), atol=1e-6)


def test_noise_only_pfa_within_2x_of_design():
    # >= 1e5 cells of noise-only maps: the per-cell crossing rate of the threshold
    cfar = CfarConfig(pfa=1e-3)
    plan = _plan(CFG, "physical", 2, 2)
    rng = np.random.default_rng(2024)
    z = (rng.standard_normal((8,) + CFG.channel_shape) + 1j * rng.standard_normal((8,) + CFG.channel_shape))
    g = _coarse_map(z, plan)
    pw = (g.real**2 + g.imag**2).astype(np.float64)
    thr = cfar_threshold(pw, cfar)
    cells = pw.size
    assert cells >= 1e5
    rate = np.count_nonzero(pw > thr) / cells
    # 8 x 82 x 256 = 168k cells, ~168 expected crossings (Poisson sd 8 %)
    assert 0.5e-3 <= rate <= 2e-3, rate


def test_noise_only_gives_few_detections():
    rng = np.random.default_rng(7)
    z = rng.standard_normal((6,) + CFG.channel_shape) + 1j * rng.standard_normal((6,) + CFG.channel_shape)
    d = detect(z)   # design Pfa 1e-6: 0.02 expected per map
    assert len(d) <= 1


def test_weak_target_detected_at_integrated_16db():
    # per-RE -21.1 dB = 16 dB after the 5120-element coherent gain: Pd >= 0.9 by design
    rng = np.random.default_rng(99)
    n = 40
    r = rng.uniform(0.0, CFG.max_range_m, n)
    v = rng.uniform(-90.0, 90.0, n)
    z = synthesize_channel(r, v, CFG, -21.1, rng)
    d = detect(z)
    hits = 0
    for p in range(n):
        got = d.for_sensor(p)
        hits += any(_cyc(x.range_m, r[p]) < 2.5 and abs(x.range_rate_mps - v[p]) < 2.6 for x in got)
    assert hits / n >= 0.85     # 40 trials: binomial sd ~ 4 % around the ~0.97 expected


def test_doppler_alias_is_flagged_and_resolved(rng):
    # 250 m/s is outside +-100.1 m/s; the pos3 pattern has a 0.88 lobe there
    shape = CFG.channel_shape
    noise = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2.0)
    z = channel_mean(180.0, 250.0, 10.0 * np.exp(1j * 0.3), CFG) + noise      # 20 dB
    d = detect(z[None])
    assert len(d) >= 1
    top = d[0]
    assert top.rate_alias and top.possibly_aliased
    assert top.range_rate_mps == pytest.approx(250.0, abs=0.05)
    assert abs(top.alt_range_rate_mps) < CFG.max_range_rate_mps + 5.0
    assert _cyc(top.range_m, 180.0) < 0.05


def test_in_region_targets_not_flagged(rng):
    r = rng.uniform(0.0, CFG.max_range_m, 20)
    v = rng.uniform(-95.0, 95.0, 20)
    d = detect(synthesize_channel(r, v, CFG, 0.0, rng))
    assert len(d) == 20
    assert not np.any(d.rate_alias)


def test_range_alias_flag_from_snr_model():
    # 700 m folds to 75.4 m; a 0.01 m^2 reflector there would give ~7 dB, the echo has ~-12 dB
    e = synthesize_scene(UP[:1], UV[:1], [[700.0, 0, 100], [300.0, 0, 100]], np.zeros((2, 3)),
                         np.random.default_rng(1), snr_db=RadarEquationSnr.for_config(CFG),
                         options=EchoOptions(include_friends=False))
    weakest = RadarEquationSnr.for_config(CFG, rcs_m2=0.01)
    d = detect(e.channels, range_alias_snr_model=weakest)
    assert len(d) == 2
    near = [x for x in d.records() if _cyc(x.range_m, 700.0 - CFG.max_range_m) < 0.5]
    far = [x for x in d.records() if _cyc(x.range_m, 300.0) < 0.5]
    assert len(near) == 1 and near[0].range_alias
    assert len(far) == 1 and not far[0].range_alias


@pytest.mark.parametrize("bad, match", [
    (np.zeros((2, 40, 128), complex), "zero energy"),
    (np.full((1, 40, 128), np.nan, complex), "finite"),
    (np.ones((40, 128), complex), "shape"),
])
def test_bad_channels_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        detect(bad)


def test_cfar_config_validates():
    with pytest.raises(ValueError, match="pfa"):
        CfarConfig(pfa=0.5)
    with pytest.raises(ValueError, match="kind"):
        CfarConfig(kind="os")
    with pytest.raises(ValueError, match="cfar"):
        detect(np.ones((1, 40, 128), complex), cfar={"pfa": 1e-6})


def test_detection_to_estimate_record(rng):
    z = synthesize_channel(100.0, 3.0, CFG, 20.0, rng)
    det = detect(z[None])[0]
    est = det.to_estimate()
    assert (est.range_m, est.range_rate_mps, est.snr_db, est.method) == \
        (det.range_m, det.range_rate_mps, det.snr_db, "refined")


def _matched_sigmas(a, b, p):
    """Per reference detection of sensor ``p``: distance (CRLB sigmas, range and rate
    combined) to the nearest fast-path detection of that sensor."""
    ia, ib = np.nonzero(a.sensor_index == p)[0], np.nonzero(b.sensor_index == p)[0]
    assert len(ia) == len(ib), (p, len(ia), len(ib))
    return np.array([np.min(np.hypot((a.range_m[ia] - b.range_m[i]) / np.sqrt(b.range_var_m2[i]),
                                     (a.range_rate_mps[ia] - b.range_rate_mps[i])
                                     / np.sqrt(b.range_rate_var_m2ps2[i]))) for i in ib])


@pytest.mark.parametrize("seed", [3, 11])
def test_fast_path_equals_reference_radar_equation_scene(seed):
    # 5 sensors x (4 friends + 3 obstacles, one folded), 47-53 dB friends to -12 dB obstacles:
    # the fast path (map-domain cancellation, per-sensor fixed-point stop) finds the same
    # detections as the session-5 loop, every estimate within 0.01 CRLB sigma
    e = _scene(seed)
    a, b = detect(e.channels), detect(e.channels, method="reference")
    assert len(a) == len(b) >= 25
    for p in range(5):
        assert np.max(_matched_sigmas(a, b, p)) < 0.01
    np.testing.assert_allclose(np.sort(a.snr_db), np.sort(b.snr_db), atol=0.01)


def test_fast_path_equals_reference_with_unresolved_friend_pairs():
    # the bench formation (circle, +-1.5 m offsets) at 20 dB per reflector: friend pairs at
    # equal range (0.1 m apart) merge into one detection. Resolved reflectors: within 0.05
    # sigma of the reference; merged pairs (a model mismatch, no single-echo CRLB): within
    # a tenth of a range bin / rate bin of the reference.
    p = 5
    ang = 2.0 * np.pi * np.arange(p) / p
    pos = np.column_stack([20 * np.cos(ang), 20 * np.sin(ang), 100.0 + np.array([0, 1.5, 0, -1.5, 0])])
    vel = np.tile([25.0, 0.0, 0.0], (p, 1))
    op = np.array([[300.0, 40, 104], [420, -150, 95], [260, 120, 100]])
    ov = np.array([[-3.0, 1, 0], [2, 2, -1], [0, -4, 1]])
    for seed in (0, 1):
        e = synthesize_scene(pos, vel, op, ov, np.random.default_rng(seed), snr_db=20.0,
                             options=EchoOptions())
        a, b = detect(e.channels), detect(e.channels, method="reference")
        assert len(a) == len(b)
        for s in range(p):
            d = _matched_sigmas(a, b, s)
            ib = np.nonzero(b.sensor_index == s)[0]
            ok = e.present[s]
            rr, vv = folded_range_m(e.range_m[s, ok]), e.range_rate_mps[s, ok]
            for i, dist in zip(ib, d):
                near = (_cyc(rr, b.range_m[i]) < CFG.range_bin_m) & (np.abs(vv - b.range_rate_mps[i])
                                                                     < CFG.range_rate_bin_mps)
                if near.sum() <= 1:
                    assert dist < 0.05, (seed, s, b[i])
                else:
                    ia = np.nonzero(a.sensor_index == s)[0]
                    j = ia[np.argmin(_cyc(a.range_m[ia], b.range_m[i]) + np.abs(a.range_rate_mps[ia] - b.range_rate_mps[i]))]
                    assert _cyc(a.range_m[j], b.range_m[i]) < 0.1 * CFG.range_bin_m
                    assert abs(a.range_rate_mps[j] - b.range_rate_mps[i]) < 0.1 * CFG.range_rate_bin_mps


def test_detect_method_validates():
    with pytest.raises(ValueError, match="method"):
        detect(np.ones((1, 40, 128), complex), method="quick")


def test_close_obstacle_pair_is_fitted_not_skipped_as_residue():
    # session 6's 5-obstacle regression (tracking bench P = 5, 5 obstacles, seed 0, scan 0, sensor 2):
    # obstacles 2 and 3 are 1.52 m / 2.03 m/s apart (0.31 / 0.41 resolution cell), every reflector
    # at 20 dB per RE. The skipped "residue" of the pair left one merged fit 0.76 m off and an
    # unfitted echo that cut every SNR of that sensor to about 10 dB (variances 10x). Now: as the
    # reference, obstacle 2 within 20 CRLB sigma (fast 7.4, reference 13: its pair partner is fitted at
    # a Doppler grating lobe in both, which biases it; before: 260 sigma) and the three distant obstacles' SNR within 0.5 dB.

    pos, vel = formation(5)
    op, ov = obstacles(5, np.random.default_rng(0))
    e = synthesize_scene(pos, vel, op, ov, np.random.default_rng([0, 0]), snr_db=20.0, options=EchoOptions())
    for method in ("fast", "reference"):
        b = detect(e.channels, method=method)
        sel = np.nonzero(b.sensor_index == 2)[0]
        for j, tol_sigma in ((2, 20.0), (0, 4.0), (1, 4.0), (4, 4.0)):
            k = np.nonzero((e.source_index[2] == j) & (e.kind[2] == e.kind[2, 0]) & e.present[2])[0][0]
            rr, vv = folded_range_m(e.range_m[2, k]), e.range_rate_mps[2, k]
            z = np.hypot((b.range_m[sel] - rr) / np.sqrt(b.range_var_m2[sel]),
                         (b.range_rate_mps[sel] - vv) / np.sqrt(b.range_rate_var_m2ps2[sel]))
            i = sel[np.argmin(z)]
            assert z.min() < tol_sigma, (method, j, z.min())
            if j != 2:
                assert abs(b.snr_db[i] - 20.0) < 0.5, (method, j, b.snr_db[i])


def _bench_scene(seed: int, n_obstacles: int = 5):
    pos, vel = formation(5)
    op, ov = obstacles(n_obstacles, np.random.default_rng(seed))
    return synthesize_scene(pos, vel, op, ov, np.random.default_rng([seed, 0]), snr_db=20.0, options=EchoOptions())


def test_block_refinement_equals_per_sensor_joint_refinement():
    # companion.isac.block_fit.refine_blocks (one padded block per sensor, batched products) is the
    # per-sensor joint refinement of multi_fit._joint_refine_each: to rounding for a batch of
    # sensors, bit for bit for one sensor alone (the mission's per-UAV call)
    e = _bench_scene(0)
    z = e.channels.astype(np.complex128)
    plan = _plan(CFG, "physical", 2, 2)
    d = detect(e.channels)
    rng = np.random.default_rng(3)
    sen = d.sensor_index
    r = d.range_m + rng.normal(0.0, 0.3, sen.size)          # a start off the optimum
    v = d.range_rate_mps + rng.normal(0.0, 0.3, sen.size)
    rb, vb, gb = refine_blocks(z, plan, sen, r, v, 30, 1e-5)
    for p in range(5):
        m = sen == p
        ro, vo, go = _joint_refine_each(z, plan, sen[m], r[m], v[m], None, 30, 1e-5)
        np.testing.assert_allclose(rb[m], ro, atol=1e-9)
        np.testing.assert_allclose(vb[m], vo, atol=1e-9)
        np.testing.assert_allclose(gb[m], go, rtol=1e-9, atol=1e-9)
        r1, v1, g1 = refine_blocks(z, plan, sen[m], r[m], v[m], 30, 1e-5)
        assert np.array_equal(r1, ro) and np.array_equal(v1, vo) and np.array_equal(g1, go), p


def test_compiled_refinement_equals_block_refinement():
    # companion.isac.refine_jit.refine_compiled (the numba sweep the fast detector runs) is
    # refine_blocks' model, sweep and stop rule in another arithmetic order: equal to rounding on a
    # start off the optimum (each sensor to its own stop; unresolved friend pairs make the gains
    # ill-conditioned, hence 1e-7 relative on g)
    e = _bench_scene(0)
    z = e.channels.astype(np.complex128)
    plan = _plan(CFG, "physical", 2, 2)
    d = detect(e.channels)
    rng = np.random.default_rng(3)
    sen = d.sensor_index
    r = d.range_m + rng.normal(0.0, 0.3, sen.size)
    v = d.range_rate_mps + rng.normal(0.0, 0.3, sen.size)
    r_in, v_in = r.copy(), v.copy()
    rb, vb, gb = refine_blocks(z, plan, sen, r, v, 30, 1e-5)
    rc, vc, gc = refine_compiled(z, plan, sen, r, v, 30, 1e-5)
    assert np.array_equal(r, r_in) and np.array_equal(v, v_in)          # inputs untouched
    np.testing.assert_allclose(rc, rb, atol=1e-6)
    np.testing.assert_allclose(vc, vb, atol=1e-6)
    np.testing.assert_allclose(gc, gb, rtol=1e-6, atol=1e-9 * np.abs(gb).max())
    assert not np.allclose(rc, r_in, atol=1e-3)                           # it did refine
    e0, g0, _ = refine_compiled(z, plan, sen[:0], r[:0], v[:0], 30, 1e-5)
    assert e0.size == 0 and g0.size == 0
