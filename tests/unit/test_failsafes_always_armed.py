"""Issue 13 item 2 (row 3): the MUAV-lost / stale-state failsafes run in every mission, the honest
status of a mission in which one fired, and the realtime catch-up of a stalled process.

The failsafe methods are exercised on small stand-ins of the processes (no zenoh, no MAVLink):
the companion's :class:`companion.companion_failsafes.CompanionFailsafes` and the MUAV's
``failsafe_states``; times in s, positions m ENU. What the companion does once the VFT hold expired
(``hold_mode="LOITER"``: no setpoint, LOITER requested as its own mode) is
tests/unit/test_authority.py::test_hold_mode_the_companion_requests_is_not_a_pilot_change."""

from __future__ import annotations

import ast
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from companion.companion_failsafes import CompanionFailsafes
from companion.failsafe import FailsafeSpec
from companion.mesh import codec
from companion.mesh.proc import REALTIME_CATCH_UP_CYCLES, MeshProcess
from companion.muav import Muav
from companion.records import FormationTargets
from sitl.mission.status import EXIT_CODES, exit_code, failsafe_counts, final_status

ROOT = Path(__file__).resolve().parents[2]
DT_S = 0.5
V_LEADER = np.array([20.0, 0.0, 0.0])


def _vfts(k: int, slot: int = 0) -> codec.VftsMsg:
    t = k * DT_S
    lead = V_LEADER * t
    ft = FormationTargets(time_s=t, uav_ids=(1, 2), targets_enu_m=np.array([lead + [0, 50, 0], lead + [0, -50, 0]]),
                          angles_rad=np.array([0.0, np.pi]), leader_position_enu_m=lead,
                          leader_velocity_enu_mps=V_LEADER.copy(), radius_m=50.0)
    return codec.VftsMsg(1, k, ft, slot=slot)


class _Companion(CompanionFailsafes):
    """The state a companion process keeps for its failsafes (companion_proc.Companion.__init__)."""

    def __init__(self, fs: FailsafeSpec) -> None:
        self.fs = fs
        self.scn = SimpleNamespace(dt_s=DT_S, orientation="heading")
        self.uid = 2
        self.events: list[dict] = []
        self._vft = {0: None, 1: None}
        self._turn_rate = 0.0
        self._muav_lost = None
        self._muav_loiter = False


def test_muav_silence_holds_the_vfts_then_loiters_then_recovers():
    fs = FailsafeSpec(muav_timeout_s=1.5, vft_hold_s=5.0)
    c = _Companion(fs)
    for k in range(10):                         # MUAV delivers cycles 0..9 (t = 0..4.5 s)
        out = c.vfts_failsafe(k * DT_S, _vfts(k), _vfts(k, 1))
        assert out[0].cycle == k and out[0].targets.reason == "uniform"
    assert c.events == []
    held = {}
    for k in range(10, 30):                     # the MUAV is silent (hung) from t = 5.0 s
        held[k] = c.vfts_failsafe(k * DT_S, None, None)
    lost = [e for e in c.events if e["kind"] == "muav-lost"]
    # declared lost in the first cycle whose VFTs are older than muav_timeout_s (4.5 + 1.5 < t)
    assert len(lost) == 1 and lost[0]["time_s"] == pytest.approx(6.5) and lost[0]["uav_id"] == 2
    # while held: the last VFTs carried forward with the leader's motion (20 m/s east), exact here
    for k in range(10, 20):
        t = k * DT_S
        assert held[k] is not None and held[k][0].targets.reason.endswith("+held")
        np.testing.assert_allclose(held[k][0].targets.targets_enu_m[0], V_LEADER * t + [0, 50, 0], atol=1e-9)
    # hold expired (age > vft_hold_s = 5 s: t > 9.5 s): no VFTs -> LOITER, once
    assert all(held[k] is None for k in range(20, 30))
    exp = [e for e in c.events if e["kind"] == "vft-hold-expired"]
    assert len(exp) == 1 and exp[0]["time_s"] == pytest.approx(10.0) and exp[0]["action"] == "LOITER"
    assert c._muav_loiter
    out = c.vfts_failsafe(30 * DT_S, _vfts(30), _vfts(30, 1))     # the MUAV is back
    assert out[0].cycle == 30 and not c._muav_loiter
    back = [e for e in c.events if e["kind"] == "muav-restored"]
    assert len(back) == 1 and back[0]["lost_s"] == pytest.approx(15.0 - 6.5) and back[0]["loitered"] is True


def test_delivered_vfts_pass_through_unchanged():
    # nominal: the always-armed failsafe must not touch the delivered messages (identity of records)
    c = _Companion(FailsafeSpec())
    for k in range(5):
        now, ahead = _vfts(k), _vfts(k, 1)
        out = c.vfts_failsafe(k * DT_S, now, ahead)
        assert out[0] is now and out[1] is ahead
    assert c.events == []


class _Muav:
    """The state the MUAV keeps for its stale-state failsafe (companion.muav.Muav.__init__)."""

    failsafe_states = Muav.failsafe_states

    def __init__(self, fs: FailsafeSpec, ids) -> None:
        self.scn = SimpleNamespace(failsafe=fs)
        self.ids = set(ids)
        self.latest: dict = {}
        self.events: list[dict] = []
        self._silent: dict = {}
        self._dropped: set = set()

    def companions(self):
        return set(self.ids)


def _state(u: int, k: int) -> codec.StateMsg:
    t = k * DT_S
    return codec.StateMsg(u, k, t, np.array([20.0 * t, 10.0 * u, 100.0]), np.array([20.0, 0.0, 0.0]))


def test_a_stale_uav_is_propagated_then_dropped_and_back_when_heard():
    fs = FailsafeSpec(muav_timeout_s=1.5, state_timeout_s=3.0)
    m = _Muav(fs, (1, 2, 3))
    for k in range(4):
        st = {u: _state(u, k) for u in (1, 2, 3)}
        for u, s in st.items():
            m.latest[("state", u)] = s
        assert m.failsafe_states(k * DT_S, st).keys() == {1, 2, 3}
    seen = {}
    for k in range(4, 16):                      # UAV 3's STATE stops after cycle 3 (t = 1.5 s)
        st = {u: _state(u, k) for u in (1, 2)}
        for u, s in st.items():
            m.latest[("state", u)] = s
        seen[k] = m.failsafe_states(k * DT_S, st)
    for k in range(4, 10):                      # propagated while age <= 3 s (t <= 4.5 s)
        assert 3 in seen[k]
        np.testing.assert_allclose(seen[k][3].position_enu_m, [20.0 * k * DT_S, 30.0, 100.0], atol=1e-9)
    assert all(3 not in seen[k] for k in range(10, 16))     # dropped: the MUAV re-spreads the VFTs
    kinds = [(e["kind"], e["time_s"]) for e in m.events]
    assert kinds == [("reports-lost", 3.5), ("uav-dropped", 5.0)]
    m.latest[("state", 3)] = _state(3, 16)
    out = m.failsafe_states(8.0, {u: _state(u, 16) for u in (1, 2, 3)})
    assert 3 in out and m.events[-1]["kind"] == "reports-restored" and not m._dropped


def test_the_process_loops_no_longer_gate_the_failsafes_on_link_faults():
    # before issue 13 item 2 the failsafes ran only `if self.rx_faults is not None` ([links] present)
    for rel in ("companion/companion_proc.py", "companion/muav.py"):
        tree = ast.parse((ROOT / rel).read_text())
        gates = [n for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr == "rx_faults"]
        assert gates == [], rel


@pytest.mark.parametrize("events, faults, status", [
    ([], 0, "ok"),
    ([{"kind": "muav-lost", "time_s": 3.0, "uav_id": 1}], 0, "degraded"),
    ([{"kind": "muav-restored", "time_s": 3.0, "uav_id": 1}], 0, "ok"),         # a recovery alone is no onset
    ([{"kind": "muav-lost", "time_s": 3.0, "uav_id": 1}], 12, "ok"),            # explained by injected faults
    ([{"kind": "uav-dropped", "time_s": 3.0, "uav_id": 1}, {"kind": "collision"}], 0, "collision"),
])
def test_status_degraded_when_a_failsafe_fired_without_an_injected_fault(events, faults, status):
    s = final_status("ok", events, [], faults_injected=faults)
    assert s == status
    assert exit_code(s) == {"ok": 0, "degraded": 6, "collision": 3}[status]
    assert EXIT_CODES["degraded"] == 6
    assert final_status("ok", events, [3], faults_injected=faults) in ("uav-lost", "collision")


def test_failsafe_counts_count_onsets_by_kind():
    ev = [{"kind": k} for k in ("muav-lost", "muav-lost", "muav-restored", "autopilot-link-lost", "avoid-start")]
    assert failsafe_counts(ev) == {"autopilot-link-lost": 1, "muav-lost": 2}


class _Proc:
    """The world's realtime wait (issue 13's catch-up; the MUAV and companions skip ahead, issue 12)."""
    wait_tick = MeshProcess.wait_tick
    _wait_tick_catch_up = MeshProcess._wait_tick_catch_up
    REALTIME_SKIP_AHEAD = False

    def __init__(self, clock: str, newest: int | None) -> None:
        self.args = SimpleNamespace(clock=clock)
        self._newest_tick = None if newest is None else codec.TickMsg(newest, newest * DT_S, 60)
        self.catch_up = {"cycles_skipped": 0, "catch_ups": 0}
        self._wlog = SimpleNamespace(warn=lambda *a: True)
        self.role, self.ident = "muav", 1
        self.forgot = None

    def forget_before(self, k):
        self.forgot = k

    def wait(self, kind, cycle, expected, timeout_s):
        return {0: codec.TickMsg(cycle, cycle * DT_S, 60)}, True


@pytest.mark.parametrize("clock, newest, expect", [
    ("realtime", 70, 70),                               # stalled 60 cycles: skip to the newest TICK
    ("realtime", 10 + REALTIME_CATCH_UP_CYCLES, 10),     # a small lag: replay normally
    ("realtime", None, 10),
    ("lockstep", 70, 10),                               # lockstep never skips
])
def test_realtime_catch_up_after_a_stall(clock, newest, expect):
    p = _Proc(clock, newest)
    p.now_s, p._cycle_end = 0.0, None
    tick = p.wait_tick(10)
    assert tick.cycle == expect
    assert p.catch_up == ({"cycles_skipped": 60, "catch_ups": 1} if expect == 70 else
                          {"cycles_skipped": 0, "catch_ups": 0})
    assert p.forgot == (70 if expect == 70 else None)
