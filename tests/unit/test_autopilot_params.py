"""Parameter table, port scheme and the JSBSim adapter's per-step state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.autopilot import instance_ports
from sitl.mavlink_surface import NavTarget
from sitl.params import ParamRejected, ParamSpec, ParamTable


def test_param_table_validates_and_notifies():
    t = ParamTable()
    seen = []
    t.on_change(lambda n, v: seen.append((n, v)))
    assert t.get("GUID_TIMEOUT") == 3.0
    t.set("GUID_TIMEOUT", 1.0)
    assert seen == [("GUID_TIMEOUT", 1.0)]
    for bad in (float("nan"), float("inf"), 0.0, 61.0):
        with pytest.raises(ParamRejected):
            t.set("GUID_TIMEOUT", bad)
    with pytest.raises(ParamRejected, match="read-only"):
        t.set("SYSID_THISMAV", 3)
    with pytest.raises(ParamRejected, match="unknown"):
        t.set("NOPE", 1)
    assert t.get("GUID_TIMEOUT") == 1.0 and len(seen) == 1
    names = [n for _, n, _ in t]
    assert len(names) == len(set(names)) and all(len(n) <= 16 for n in names)
    assert t.name_at(t.index_of("SR_ATTITUDE")) == "SR_ATTITUDE"
    with pytest.raises(ValueError):
        ParamSpec("X", 5.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        ParamSpec("A" * 17, 0.0, 0.0, 1.0)


def test_port_scheme():
    assert instance_ports(0) == (5760, 5761)
    assert instance_ports(3) == (5790, 5791)
    assert instance_ports(2, base_port=20000) == (20020, 20021)
    with pytest.raises(ValueError):
        instance_ports(-1)


def test_jsbsim_flight_lean_state_matches_full_state():
    from sitl.jsbsim_flight import JsbsimFlight

    params = ParamTable()
    f = JsbsimFlight((10.0, -20.0, 120.0), math.radians(45.0), 25.0, 1.0 / 120.0, params=params)
    assert "RLL2SRV_P" in params and params.get("RLL2SRV_P") == pytest.approx(f.att.gains.roll_kp)
    tgt = NavTarget("attitude", True, roll_rad=math.radians(20), pitch_rad=0.05, throttle=0.5)
    for _ in range(240):
        f.step(tgt)
    lean, full = f.state(), f.sim_state()
    np.testing.assert_allclose(lean.position_enu_m, full.position_enu_m, atol=1e-9)
    np.testing.assert_allclose(lean.velocity_enu_mps, full.velocity_enu_mps, atol=1e-9)
    for a, b in ((lean.roll_rad, full.roll_rad), (lean.pitch_rad, full.pitch_rad), (lean.yaw_rad, full.yaw_rad),
                 (lean.airspeed_mps, full.airspeed_mps), (lean.beta_rad, full.beta_rad),
                 (lean.throttle, full.throttle)):
        assert a == pytest.approx(b, abs=1e-9)
    np.testing.assert_allclose(lean.body_rates_rps, full.body_rates_rps, atol=1e-12)
    assert abs(math.degrees(lean.roll_rad) - 20.0) < 3.0  # and it flies the target
    # a gain parameter reaches the controller
    params.set("RLL2SRV_P", 2.0)
    assert f.att.gains.roll_kp == 2.0
    # disarmed: throttle forced to 0
    f.step(NavTarget("attitude", False, roll_rad=0.0, pitch_rad=0.0, throttle=0.8))
    assert f.state().throttle == 0.0
