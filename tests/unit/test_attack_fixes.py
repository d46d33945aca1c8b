"""Bugs the attack suite found (issue 13 row 1 replayed with --no-signing to the ground): the
companion of a UAV stopped on the ground died of ``speed must be >= 1.0 m/s``, and the MUAV died of
``KeyError`` when a released UAV's companion was then lost."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from companion import kinetics as K
from companion.muav import formation_changes
from companion.pipeline.actuate import Actuator, model_velocity


def test_model_velocity_raises_slow_velocities_to_the_model_minimum_only():
    v = np.array([20.0, 3.0, -1.0])
    assert np.array_equal(model_velocity(v), v)
    slow = model_velocity([0.2, 0.1, 0.0])
    assert K.MIN_MODEL_AIRSPEED_MPS <= np.linalg.norm(slow) <= K.MIN_MODEL_AIRSPEED_MPS * (1 + 1e-8)
    for d in np.random.default_rng(0).normal(size=(200, 3)):       # never rounds below the minimum
        assert np.linalg.norm(model_velocity(0.3 * d / np.linalg.norm(d))) >= K.MIN_MODEL_AIRSPEED_MPS
    assert slow[0] > 0 and slow[1] > 0 and abs(slow[0] / slow[1] - 2.0) < 1e-12     # same direction
    assert np.allclose(model_velocity([0.0, 0.0, 0.0]), [K.MIN_MODEL_AIRSPEED_MPS, 0.0, 0.0], rtol=1e-8)


def test_actuator_survives_an_aircraft_stopped_on_the_ground():
    act = Actuator()
    for k, vel in enumerate(([25.0, 0.0, 0.0], [0.24, 0.0, 0.0], [0.0, 0.0, 0.0], [0.17, 0.17, 0.0])):
        a, sp = act.update(0.5 * k, np.array([0.0, 0.0, 0.5]), np.array(vel), 0.0, np.array([25.0, 0.0, 0.0]))
        assert np.all(np.isfinite(a)) and np.isfinite(sp.roll_rad) and np.isfinite(sp.thrust)


def test_formation_changes_of_a_released_uav_that_is_then_lost():
    st = lambda inf: SimpleNamespace(in_formation=inf, authority="released")    # noqa: E731
    out, evs = formation_changes(1.0, {1: st(False), 2: st(True)}, set())
    assert out == {1} and [e["kind"] for e in evs] == ["uav-released"]
    out, evs = formation_changes(2.0, {2: st(True)}, out)                  # UAV 1's companion is gone
    assert out == set() and evs == []
    out, evs = formation_changes(3.0, {1: st(True), 2: st(True)}, {1})     # back in the formation
    assert out == set() and [e["kind"] for e in evs] == ["uav-engaged"]
