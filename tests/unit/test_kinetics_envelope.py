"""companion.envelope: the committed envelope.json loads and is self-consistent."""

from __future__ import annotations

import json
import math

import pytest

from companion.constants import GRAVITY_MPS2
from companion.envelope import AircraftEnvelope, load_envelope, save_envelope


def test_committed_envelope_is_consistent():
    env = load_envelope()
    # stall speed is the 1-g speed at C_L,max (tolerance 3 %: measured figures may differ slightly)
    vs = math.sqrt(2 * env.mass_kg * GRAVITY_MPS2 / (env.air_density_kgpm3 * env.wing_area_m2 * env.cl_max))
    assert abs(env.stall_speed_mps - vs) / vs < 0.03
    assert env.min_airspeed_mps >= 1.2 * env.stall_speed_mps
    # at max level speed thrust balances drag within 10 %
    q = 0.5 * env.air_density_kgpm3 * env.max_airspeed_mps ** 2
    cl = env.mass_kg * GRAVITY_MPS2 / (q * env.wing_area_m2)
    d = q * env.wing_area_m2 * (env.cd0 + env.k_induced * cl * cl)
    assert abs(float(env.max_thrust_at(env.max_airspeed_mps)) - d) / d < 0.10
    assert abs(float(env.stall_load_factor_at(env.stall_speed_mps)) - 1.0) < 0.07


def test_round_trip_and_bad_files(tmp_path):
    env = load_envelope()
    p = tmp_path / "e.json"
    save_envelope(env, p, {"comment": "x"})
    assert load_envelope(path=p) == env
    d = json.loads(p.read_text())
    d["bogus_field"] = 1
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="bogus_field"):
        load_envelope(path=p)
    d = env.to_dict()
    d["min_airspeed_mps"] = 100.0
    with pytest.raises(ValueError, match="airspeeds"):
        AircraftEnvelope(**d)
    d = env.to_dict()
    d["mass_kg"] = float("nan")
    with pytest.raises(ValueError, match="mass_kg"):
        AircraftEnvelope(**d)
