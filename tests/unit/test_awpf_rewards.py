"""AWPF rewards: eq. (13), (14), (19), (64), (65) and the FWPF references at hand-computed points."""

import numpy as np
import pytest

from companion.awpf import rewards as R


@pytest.mark.parametrize("e_d, w1, w2", [
    (0.0, 0.05, 0.95), (2.0, 0.05, 0.95), (3.0, 0.05, 0.95),      # eq. (64)-(65) first case (<= 3 m)
    (10.0, 0.2, 0.8), (40.0, 0.5, 0.5), (160.0, 0.8, 0.2),         # e/(e+40), 40/(e+40)
])
def test_awpf_weights_hand_points(e_d, w1, w2):
    a, b = R.awpf_weights(e_d)
    assert a == pytest.approx(w1, abs=1e-12) and b == pytest.approx(w2, abs=1e-12)
    assert a + b == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("e_d, e_v, expected", [
    (2.0, 1.0, -(0.05 * 2 + 0.95 * 1)),          # -1.05
    (3.0, 0.0, -0.15),
    (10.0, 2.0, -(0.2 * 10 + 0.8 * 2)),          # -3.6
    (40.0, 4.0, -(0.5 * 40 + 0.5 * 4)),          # -22
    (160.0, 60.0, -(0.8 * 160 + 0.2 * 60)),      # -140
])
def test_reward_awpf_eq19(e_d, e_v, expected):
    assert float(R.reward_awpf(e_d, e_v)) == pytest.approx(expected, abs=1e-12)
    assert float(R.reward("awpf", e_d, e_v)) == pytest.approx(expected, abs=1e-12)


def test_w2_inverse_proportional_far():
    # eq. (19): w2 ~ 1/e_d for e_d >> 40 m
    e = np.array([400.0, 800.0, 1600.0])
    _, w2 = R.awpf_weights(e)
    assert np.allclose(w2 * (e + 40.0), 40.0)
    assert w2[0] / w2[1] == pytest.approx(840.0 / 440.0)


def test_fixed_weight_references():
    assert float(R.reward_fwpf_d(7.5)) == -7.5
    assert float(R.reward("fwpf-d", 7.5, 99.0)) == -7.5
    assert float(R.reward_fwpf_dv(10.0, 2.0)) == pytest.approx(-(0.05 * 10 + 0.95 * 2))
    assert float(R.reward("fwpf-dv", 100.0, 2.0)) == pytest.approx(-(5.0 + 1.9))


def test_errors_eq13_eq14():
    assert float(R.distance_error([3.0, 4.0, 12.0], [0.0, 0.0, 0.0])) == pytest.approx(13.0)
    assert float(R.velocity_error([1.0, 2.0, 2.0], [0.0, 0.0, 0.0])) == pytest.approx(3.0)


def test_formation_error_and_reward():
    vft = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    uav = np.array([[0.0, 0.0, 0.0], [12.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    # pairs: (0,1) 12 vs 10 -> 2; (0,2) 10 vs 10 -> 0; (1,2) sqrt(244) vs sqrt(200)
    expected = (2.0 + 0.0 + abs(np.sqrt(244.0) - np.sqrt(200.0))) / 3
    assert R.formation_error(uav, vft) == pytest.approx(expected)
    e_d = R.distance_error(vft, uav)
    assert R.reward_fwpf_d_f(e_d, uav, vft) == pytest.approx(-(2.0 / 3) - expected)


@pytest.mark.parametrize("bad", [np.nan, -1.0])
def test_bad_errors_raise(bad):
    with pytest.raises(ValueError, match="e_d_m"):
        R.reward_awpf(bad, 1.0)
    with pytest.raises(ValueError, match="e_v_mps"):
        R.reward_fwpf_dv(1.0, bad)


def test_unknown_variant_raises():
    with pytest.raises(ValueError, match="unknown reward variant"):
        R.reward("awpf2", 1.0, 1.0)
