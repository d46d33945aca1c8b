"""Issue 14 item 7: one cached default DmrsConfig; formation CRLB input checks."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fusion import formation_crlb as fc
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import estimate
from sitl.echo import synthesize_channel

U5 = np.array([[0, 0, 100.0], [20, 0, 100], [0, 20, 100], [-20, 0, 100], [0, -20, 95]])
UD5 = np.tile([25.0, 0.0, 0.0], (5, 1))
S, SD = np.array([400.0, 30.0, 100.0]), np.zeros(3)


def test_default_config_is_one_cached_instance():
    a, b = DmrsConfig.paper_table1(), DmrsConfig.paper_table1()
    assert a is b and a == DmrsConfig()
    assert a.max_range_m == pytest.approx(DmrsConfig().max_range_m, abs=1e-12)
    # the shared instance cannot be altered through its arrays
    with pytest.raises(ValueError):
        a.dmrs_symbol_indices[0] = 5


def test_config_none_gives_the_explicit_result():
    z1 = synthesize_channel(123.0, 4.0, None, 20.0, np.random.default_rng(3))
    z2 = synthesize_channel(123.0, 4.0, DmrsConfig(), 20.0, np.random.default_rng(3))
    np.testing.assert_array_equal(z1, z2)
    assert estimate(z1) == estimate(z1, DmrsConfig())


def _var(p):
    return np.full(p, 1e-4), np.full(p, 1e-4)


def test_crlb_with_three_uavs_raises_instead_of_garbage():
    with pytest.raises(ValueError, match="at least 4"):
        fc.crlb(S, SD, U5[:3], UD5[:3], *_var(3))
    with pytest.raises(ValueError, match="at least 4"):
        fc.formation_bound(S, SD, U5[:3], UD5[:3], *_var(3))
    # four UAVs out of one plane: full rank, finite
    idx = [0, 1, 2, 4]
    assert np.all(np.isfinite(fc.crlb(S, SD, U5[idx], UD5[idx], *_var(4))))


def test_absolute_bound_needs_three():
    idx = [0, 1, 4]          # out of one plane
    assert np.all(np.isfinite(fc.crlb_absolute(S, SD, U5[idx], UD5[idx], *_var(3))))
    with pytest.raises(ValueError, match="at least 3"):
        fc.crlb_absolute(S, SD, U5[:2], UD5[:2], *_var(2))


@pytest.mark.parametrize("which, value, match", [
    ("sensor_pos", "nan", "sensor_pos must be finite"),
    ("sensor_vel", "nan", "sensor_vel must be finite"),
    ("obstacle_pos", "nan", "obstacle_pos must be finite"),
    ("range_var_m2", "zero", "range_var_m2 must be > 0"),
    ("rate_var_m2ps2", "short", "rate_var_m2ps2 must have shape"),
    ("sensor_pos", "on_obstacle", "sits on the obstacle"),
])
def test_bad_inputs_raise(which, value, match):
    args = dict(obstacle_pos=S.copy(), obstacle_vel=SD.copy(), sensor_pos=U5.copy(),
                sensor_vel=UD5.copy(), range_var_m2=np.full(5, 1e-4), rate_var_m2ps2=np.full(5, 1e-4))
    if value == "nan":
        args[which] = args[which].astype(float)
        args[which].flat[1] = np.nan
    elif value == "zero":
        args[which][2] = 0.0
    elif value == "short":
        args[which] = args[which][:4]
    elif value == "on_obstacle":
        args[which][3] = S
    for f in (fc.crlb, fc.fim, fc.crlb_absolute):
        with pytest.raises(ValueError, match=match):
            f(*args.values())


def test_batched_bound_still_matches_unbatched():
    rv, vv = _var(5)
    one = fc.crlb(S, SD, U5, UD5, rv, vv)
    many = fc.crlb(np.stack([S, S]), np.stack([SD, SD]), np.stack([U5, U5]), np.stack([UD5, UD5]),
                   np.stack([rv, rv]), np.stack([vv, vv]))
    np.testing.assert_allclose(many[1], one, rtol=1e-12)
    np.testing.assert_allclose(fc.fim_unchecked(S, SD, U5, UD5, rv, vv), fc.fim(S, SD, U5, UD5, rv, vv))


def test_predicted_eps_p_is_inf_below_four_uavs():
    o = np.concatenate([S, SD])
    assert fc.predicted_eps_p(o, 0.5, U5[:3], UD5[:3], *_var(3)) == np.inf
    e = fc.predicted_eps_p(o, 0.5, U5, UD5, *_var(5))
    assert np.isfinite(e) and e > 0
