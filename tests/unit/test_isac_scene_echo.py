"""Scene echo model (sitl.echo.synthesize_scene): every reflector in view, folding, options."""

from __future__ import annotations

import numpy as np
import pytest

from companion.constants import AIRFRAME_RCS_M2, SPEED_OF_LIGHT_MPS
from companion.isac.dmrs import DmrsConfig
from companion.isac.snr import RadarEquationSnr
from sitl.echo import (KIND_CLUTTER, KIND_FRIEND, KIND_OBSTACLE, EchoOptions, channel_mean,
                       cp_overrun_amplitude, folded_range_m, synthesize_channel, synthesize_scene)

CFG = DmrsConfig.paper_table1()
UP = np.array([[0.0, 0.0, 100.0], [20.0, 0.0, 100.0], [0.0, 20.0, 100.0]])
UV = np.tile([25.0, 0.0, 0.0], (3, 1))
NONE3 = np.zeros((0, 3))


def test_single_reflector_reduces_to_synthesize_channel():
    op, ov = np.array([[300.0, 10.0, 120.0]]), np.array([[0.0, 3.0, 0.0]])
    e = synthesize_scene(UP, UV, op, ov, np.random.default_rng(5), options=EchoOptions.paper())
    z = synthesize_channel(e.range_m[:, 0], e.range_rate_mps[:, 0], CFG, 20.0,
                           np.random.default_rng(5))
    np.testing.assert_allclose(e.channels, z, rtol=0, atol=1e-12)
    assert e.channels.shape == (3,) + CFG.channel_shape
    np.testing.assert_allclose(e.snr_db, 20.0)


def test_folding_puts_700m_at_700_minus_max_range():
    assert CFG.max_range_m == pytest.approx(624.57, abs=0.01)
    assert folded_range_m(700.0) == pytest.approx(700.0 - CFG.max_range_m, abs=1e-9)
    # the grid itself folds: a target at 700 m gives the channel of one at 75.43 m
    up, uv = UP[:1], np.zeros((1, 3))
    far = synthesize_scene(up, uv, [[700.0, 0.0, 100.0]], [[0.0, 0.0, 0.0]], np.random.default_rng(1),
                           options=EchoOptions.paper())
    near = synthesize_scene(up, uv, [[700.0 - CFG.max_range_m, 0.0, 100.0]], [[0.0, 0.0, 0.0]],
                            np.random.default_rng(1), options=EchoOptions.paper())
    assert far.range_m[0, 0] == pytest.approx(700.0)
    np.testing.assert_allclose(far.channels, near.channels, rtol=0, atol=1e-9)


def test_power_adds_up():
    # 3 obstacles + 2 friends per sensor; mean energy per RE = noise + sum of SNRs (linear)
    op = np.array([[300.0, 0.0, 100.0], [150.0, 80.0, 90.0], [400.0, -50.0, 110.0]])
    ov = np.zeros((3, 3))
    rng = np.random.default_rng(11)
    energy = []
    for _ in range(60):
        e = synthesize_scene(UP, UV, op, ov, rng, snr_db=10.0)
        energy.append(np.mean(np.abs(e.channels) ** 2, axis=(1, 2)))
    want = 1.0 + np.sum(np.where(e.present, 10.0 ** (e.snr_db / 10.0), 0.0), axis=1)
    assert np.all(e.present.sum(axis=1) == 5)
    # random gain phases make the cross terms average out: 60 draws, relative std ~ 2 %
    np.testing.assert_allclose(np.mean(energy, axis=0), want, rtol=0.06)


def test_friends_are_reflectors_and_self_is_absent():
    e = synthesize_scene(UP, UV, NONE3, NONE3, np.random.default_rng(2), snr_db=RadarEquationSnr.for_config(CFG))
    assert e.kind.shape == (3, 3) and np.all(e.kind == KIND_FRIEND)
    np.testing.assert_array_equal(e.present, ~np.eye(3, dtype=bool))
    np.testing.assert_allclose(e.range_m[0, 1:], [20.0, 20.0])
    np.testing.assert_allclose(e.range_m[1, 2], np.sqrt(800.0))
    ref = RadarEquationSnr.for_config(CFG).snr_db(20.0) + 10 * np.log10(AIRFRAME_RCS_M2)
    assert e.snr_db[0, 1] == pytest.approx(ref, abs=1e-9)
    off = synthesize_scene(UP, UV, NONE3, NONE3, np.random.default_rng(2),
                           options=EchoOptions(include_friends=False))
    assert off.range_m.shape == (3, 0)


def test_radar_equation_scales_with_rcs():
    model = RadarEquationSnr.for_config(CFG)
    op = np.array([[200.0, 0.0, 100.0], [200.0, 0.0, 100.0]])
    e = synthesize_scene(UP[:1], UV[:1], op, np.zeros((2, 3)), np.random.default_rng(0),
                         obstacle_rcs_m2=[1.0, 0.1], snr_db=model)
    assert e.snr_db[0, 0] - e.snr_db[0, 1] == pytest.approx(10.0, abs=1e-9)
    assert e.snr_db[0, 0] == pytest.approx(float(model.snr_db(np.hypot(200.0, 0.0))), abs=1e-9)


def test_cp_overrun_linear():
    t_u = 1.0 / CFG.subcarrier_spacing_hz
    r_cp = CFG.cyclic_prefix_range_m
    r_half = SPEED_OF_LIGHT_MPS * (CFG.cyclic_prefix_s + 0.5 * t_u) / 2.0
    a = cp_overrun_amplitude([0.5 * r_cp, r_cp, r_half, 5000.0], CFG, "linear")
    np.testing.assert_allclose(a, [1.0, 1.0, 0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(cp_overrun_amplitude([r_half], CFG, "none"), [1.0])
    e = synthesize_scene(UP[:1], UV[:1], [[r_half, 0.0, 100.0]], [[0.0, 0.0, 0.0]],
                         np.random.default_rng(0), snr_db=10.0,
                         options=EchoOptions(include_friends=False, cp_overrun="linear"))
    # lost power 10 * (1 - 0.25) becomes interference; SNR against the total noise
    assert e.noise_var[0] == pytest.approx(1.0 + 7.5, rel=1e-9)
    assert e.snr_db[0, 0] == pytest.approx(10 * np.log10(2.5 / 8.5), abs=1e-9)


def test_range_migration_adds_the_coupling_phase():
    op, ov = np.array([[150.0, 0.0, 100.0]]), np.zeros((1, 3))
    up, uv = UP[:1], np.array([[30.0, 0.0, 0.0]])
    z0 = synthesize_scene(up, uv, op, ov, np.random.default_rng(9), options=EchoOptions.paper())
    z1 = synthesize_scene(up, uv, op, ov, np.random.default_rng(9),
                          options=EchoOptions(include_friends=False, range_migration=True))
    b = 10.0 * np.exp(1j * np.random.default_rng(9).uniform(0.0, 2 * np.pi, size=(1, 1)))[0, 0]
    r, v = z0.range_m[0, 0], z0.range_rate_mps[0, 0]
    mean0 = channel_mean(r, v, b, CFG)
    t_m = CFG.dmrs_symbol_indices * CFG.symbol_duration_s
    coupling = np.exp(-1j * v * t_m[:, None] * CFG.range_phase_rad_per_m[None, :])
    np.testing.assert_allclose(z1.channels[0] - z0.channels[0], mean0 * (coupling - 1.0),
                               rtol=0, atol=1e-9)
    assert v == pytest.approx(-30.0)


def test_clutter_geometry_and_power():
    opts = EchoOptions(include_friends=False, clutter_cnr_db=20.0, clutter_patches=64)
    e = synthesize_scene(UP, UV, NONE3, NONE3, np.random.default_rng(4), options=opts, ground_alt_m=0.0)
    c = e.kind == KIND_CLUTTER
    assert c.sum() == 3 * 64 and np.all(e.present[c])
    # slant ranges between the height (100 m) and h / cos(60 deg) = 200 m
    assert np.all(e.range_m[c] >= 100.0 - 1e-9) and np.all(e.range_m[c] <= 200.0 + 1e-9)
    # static ground seen from a UAV flying east at 25 m/s: |rate| <= 25 sin(60 deg)
    assert np.all(np.abs(e.range_rate_mps[c]) <= 25.0 * np.sin(np.deg2rad(60.0)) + 1e-9)
    total = np.sum(10.0 ** (e.snr_db / 10.0), axis=1)
    # Rayleigh shares of 64 patches: the total is within ~3 sigma (37 %) of the CNR
    np.testing.assert_allclose(total, 100.0, rtol=0.4)
    assert not np.any(e.kind == KIND_OBSTACLE)


@pytest.mark.parametrize("kw, match", [
    ({"sensor_pos_enu_m": np.zeros((2, 2))}, "sensor_pos_enu_m"),
    ({"obstacle_pos_enu_m": [[np.nan, 0.0, 0.0]]}, "obstacle_pos_enu_m"),
    ({"obstacle_rcs_m2": -1.0}, "obstacle_rcs_m2"),
    ({"rng": None}, "rng"),
])
def test_bad_input_raises(kw, match):
    args = dict(sensor_pos_enu_m=UP, sensor_vel_enu_mps=UV, obstacle_pos_enu_m=[[100.0, 0, 0]],
                obstacle_vel_enu_mps=[[0.0, 0, 0]], rng=np.random.default_rng(0))
    args.update(kw)
    if "sensor_pos_enu_m" in kw:
        args["sensor_vel_enu_mps"] = np.zeros((2, 2))
    with pytest.raises(ValueError, match=match):
        synthesize_scene(**args)


def test_options_validate():
    with pytest.raises(ValueError, match="cp_overrun"):
        EchoOptions(cp_overrun="full")
    with pytest.raises(ValueError, match="model"):
        EchoOptions(model="magic")
    p = EchoOptions.paper()
    assert (p.model, p.include_friends, p.clutter_cnr_db, p.cp_overrun, p.range_migration) == \
        ("paper", False, None, "none", False)
