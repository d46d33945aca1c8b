"""Issue 15: a companion's ``failsafe.vft_hold_reference = "planned"`` hold in a mission whose leader
flies in the air mass (``[leader] speed_reference = "air"``) carries the leader state the MUAV last
sent on in the air mass with the companion's own wind estimate (no world truth), instead of the
precomputed calm ground path (metres off after a minute in a 6 m/s crosswind). Times s, ENU m, m/s."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from companion.companion_failsafes import CompanionFailsafes
from companion.failsafe import FailsafeSpec
from companion.guidance.air_leader import AirLeaderPath, air_leader_hold
from companion.mesh import codec
from companion.scenario import load_scenario
from sitl.mission.runner import nominal_targets

WIND = np.array([0.4, -6.0, 0.0])        # ENU m/s: about fixedwing_wind's 6 m/s from the north


class _Companion(CompanionFailsafes):
    """The failsafe state of a companion process (companion_proc.Companion.__init__), its actuator's
    wind estimate the one given."""

    def __init__(self, scn, fs: FailsafeSpec, wind_enu_mps) -> None:
        self.fs, self.scn, self.uid, self.events = fs, scn, 2, []
        self._vft = {0: None, 1: None}
        self._turn_rate = 0.0
        self._muav_lost = None
        self._muav_loiter = False
        self.actuator = SimpleNamespace(wind_enu_mps=np.asarray(wind_enu_mps, dtype=np.float64))


def _muav_path(scn, until_s):
    path = AirLeaderPath(scn.leader, 200.0)
    path.advance(until_s, WIND)
    return path


def test_air_leader_hold_reproduces_the_muavs_leader_from_its_last_state():
    scn = load_scenario("fixedwing_wind")
    path = _muav_path(scn, 55.0)
    p0, v0 = path.position(55.0), path.velocity(55.0)
    path.advance(70.0, WIND)                     # the MUAV goes on with the same estimate
    for t in (55.0, 55.5, 60.0, 62.35, 70.0):   # across the turn entry at 60 s, and between grid points
        p, v = air_leader_hold(scn.leader, 55.0, p0, v0, t, WIND)
        np.testing.assert_allclose(p, path.position(t), atol=1e-6)
        np.testing.assert_allclose(v, path.velocity(t), atol=1e-9)
    with pytest.raises(ValueError, match="grid"):
        air_leader_hold(scn.leader, 55.05, p0, v0, 60.0, WIND)


def test_planned_hold_in_an_air_mass_mission_follows_the_air_mass_leader():
    scn = load_scenario("fixedwing_wind")
    assert scn.leader.speed_reference == "air"
    path = _muav_path(scn, 55.0)
    c = _Companion(scn, FailsafeSpec(vft_hold_reference="planned", muav_timeout_s=1.5, vft_hold_s=20.0), WIND)
    k_last = int(round(55.0 / scn.dt_s))
    for k in range(k_last - 3, k_last + 1):      # the MUAV delivers up to t = 55 s, then is silent
        ft = nominal_targets(scn, path, k * scn.dt_s)
        c.vfts_failsafe(k * scn.dt_s, codec.VftsMsg(1, k, ft, slot=0), codec.VftsMsg(1, k, ft, slot=1))
    held = c.vfts_failsafe(65.0, None, None)[0].targets
    path.advance(65.0, WIND)
    want = nominal_targets(scn, path, 65.0)      # what the MUAV would have sent at 65 s
    assert held.reason.endswith("+held")
    np.testing.assert_allclose(held.targets_enu_m, want.targets_enu_m, atol=1e-6)
    # the calm ground path (the hold before this fix) is tens of metres away by now
    ground = scn.leader.path(200.0)
    assert np.linalg.norm(ground.position(65.0) - want.leader_position_enu_m) > 10.0
