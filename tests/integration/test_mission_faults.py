"""Issue 8 must-show rows on the multi-process lockstep mission (real JSBSim autopilots, pymavlink
over UDP, real zenoh): link impairments from the scenario's [links] table and the failsafes.

Shorter windows than the bench (scripts/bench_faults.py flies the whole 400 s scenario): 80 s of
the fixedwing scenario (following phase from ~22 s; the leader turns from 60 s), seed 3, dt 0.5 s.
"""

import numpy as np
import pytest

from sitl.mission.bench_faults import (
    Row,
    formation_error,
    recovery_time_s,
    rows,
    scenario_text,
)
from sitl.mission.launcher import run
from sitl.mission.mesh_record import load_faults, load_run

pytestmark = pytest.mark.sitl

WINDOW_S = 80.0
PARTITION_S = (62.0, 72.0)          # in the leader's turn: the held VFTs must turn with it
BLACKOUT_S = (30.0, 32.0)


def _fly(tmp_path_factory, row: Row, duration_s: float = WINDOW_S):
    d = tmp_path_factory.mktemp(row.name)
    scn = d / f"{row.name}.toml"
    scn.write_text(scenario_text("fixedwing", row))
    summary = run([str(scn), "--out", str(d / "run"), "--quiet", "--no-plots", "--seed", "3", "--dt", "0.5",
                   "--duration", str(duration_s)])
    assert summary["status"] == "ok", summary["status"]
    return summary, load_run(d / "run"), d / "run"


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    return _fly(tmp_path_factory, rows()[0])


def _row(name):
    return next(r for r in rows(PARTITION_S[0], BLACKOUT_S[0]) if r.name == name)


def test_30pct_zenoh_20pct_mavlink_loss_no_collision_following_within_2x_nominal(nominal, tmp_path_factory):
    s, r, d = _fly(tmp_path_factory, _row("loss"))
    s0 = nominal[0]
    assert not s["collision"] and not s0["collision"]
    assert s["following_error_mean_m"] <= 2.0 * s0["following_error_mean_m"], (s["following_error_mean_m"],
                                                                              s0["following_error_mean_m"])
    faults = load_faults(d)
    kinds = {f.kind.value for f in faults}
    tables = {f.link.split(" ")[0] for f in faults}
    assert kinds == {"loss"} and tables == {"zenoh.all", "mavlink.to_autopilot", "mavlink.to_companion"}
    # every Zenoh flow and both MAVLink directions of every UAV lost packets, and the log is per link
    links = {f.link for f in faults}
    for u in range(1, 6):
        assert f"mavlink.to_autopilot uav{u}" in links and f"mavlink.to_companion uav{u}" in links
        assert f"zenoh.all uav{u}->muav" in links and f"zenoh.all muav->uav{u}" in links
    # the VFT/STATE loss on the MUAV's links: 30 % of (80 s / 0.5 s) x 5 UAVs states, +-5 sigma
    n = int(WINDOW_S / 0.5) * 5
    lost = sum(1 for f in faults if f.link.startswith("zenoh.all uav") and f.link.endswith("->muav")
               and f.detail.startswith("random loss"))
    # states (n) + reports (n / 2) reach the MUAV over these links
    m = n + n // 2
    assert abs(lost - 0.3 * m) < 5 * np.sqrt(m * 0.3 * 0.7), (lost, m)
    assert not any(e["kind"] == "vft-hold-expired" for e in r.events)


def test_10s_muav_partition_no_collision_formation_back_to_nominal_within_10s(nominal, tmp_path_factory):
    row = _row("partition")
    s, r, d = _fly(tmp_path_factory, row)
    assert not s["collision"]
    ev = r.events
    lost = {e["uav_id"]: e["time_s"] for e in ev if e["kind"] == "muav-lost"}
    back = {e["uav_id"]: e["time_s"] for e in ev if e["kind"] == "muav-restored"}
    assert set(lost) == set(back) == {1, 2, 3, 4, 5}
    # detected within muav_timeout_s (1.5 s) + one cycle; restored in the first cycle after
    assert all(PARTITION_S[0] < t <= PARTITION_S[0] + 2.0 for t in lost.values()), lost
    assert all(PARTITION_S[1] <= t <= PARTITION_S[1] + 0.5 for t in back.values()), back
    assert not any(e["kind"] == "vft-hold-expired" for e in ev)         # 10 s < the 15 s hold
    reports_lost = {e["uav_id"] for e in ev if e["kind"] == "reports-lost"}
    assert reports_lost == {1, 2, 3, 4, 5}                              # the MUAV saw it too
    assert all(f.kind.value == "blackout" and f.link.startswith("node.muav") for f in load_faults(d))
    rec = recovery_time_s(r, nominal[1], PARTITION_S)
    assert rec is not None and rec <= 10.0, rec
    # the formation flew on during the partition (held VFTs turning with the leader): bounded error
    t = r["time_s"]
    inside = (t >= PARTITION_S[0]) & (t < PARTITION_S[1])
    assert np.nanmax(formation_error(r)[inside]) < 10.0


def test_2s_mavlink_blackout_autopilot_loiters_then_companion_takes_control_back(nominal, tmp_path_factory):
    s, r, d = _fly(tmp_path_factory, _row("mavlink-blackout"), duration_s=50.0)
    assert not s["collision"]
    b0, b1 = BLACKOUT_S
    aps = r.meta["autopilots"]
    assert set(aps) == {"1", "2", "3", "4", "5"}
    for u, ap in aps.items():
        ch = ap["mode_changes"]
        loiter = [t for t, m, why in ch if m == "LOITER" and "timeout" in why]
        guided = [t for t, m, why in ch if m == "GUIDED" and t > b0]
        # the guided timeout (1.5 s after the last setpoint, sent <= 0.125 s before the blackout)
        assert len(loiter) == 1 and b0 + 1.3 <= loiter[0] <= b0 + 1.6, (u, ch)
        assert len(guided) == 1 and b1 <= guided[0] <= b1 + 2.0, (u, ch)   # taken back after the link returned
        assert ap["counters"]["guid_tmo"] == 1
    ev = r.events
    for kind in ("autopilot-link-lost", "autopilot-link-restored", "guided-lost", "guided-restored"):
        assert {e["uav_id"] for e in ev if e["kind"] == kind} == {1, 2, 3, 4, 5}, kind
    assert all(b0 < e["time_s"] < b1 for e in ev if e["kind"] == "autopilot-link-lost")
    assert all(b1 <= e["time_s"] <= b1 + 2.0 for e in ev if e["kind"] == "guided-restored")
    # and it flies back to the formation: the formation error is back to nominal within 10 s
    rec = recovery_time_s(r, nominal[1], BLACKOUT_S)
    assert rec is not None and rec <= 10.0, rec
    assert {f.kind.value for f in load_faults(d)} == {"blackout"}


ALL_MECHANISMS = Row("mechanisms", """[links.mavlink]
loss_prob = 0.1
delay_s = 0.02
jitter_s = 0.03
duplicate_prob = 0.05
reorder_prob = 0.05
corrupt_prob = 0.05

[links.zenoh.all]
loss_prob = 0.1
jitter_s = 0.6
duplicate_prob = 0.1
reorder_prob = 0.1
corrupt_prob = 0.05

[links.zenoh.states.gilbert_elliott]
p_good_to_bad = 0.05
p_bad_to_good = 0.3
""")


def test_impaired_lockstep_mission_is_deterministic_with_every_mechanism(tmp_path_factory):
    # delays into later cycles, duplicates, reordering, corruption and bursty loss on every flow and
    # both MAVLink directions: no process crashes, and the same seed gives the same mission and faults
    runs = [_fly(tmp_path_factory, ALL_MECHANISMS, duration_s=10.0) for _ in range(2)]
    (sa, ra, da), (sb, rb, db) = runs
    for k in ra.arrays:
        np.testing.assert_array_equal(ra[k], rb[k], err_msg=k)
    assert ra.events == rb.events
    fa, fb = load_faults(da), load_faults(db)
    assert fa == fb
    kinds = {f.kind.value for f in fa}
    assert {"loss", "burst_loss", "duplicate", "reorder", "corrupt"} <= kinds, kinds
    assert len(ra["time_s"]) == 20


def test_vft_hold_expires_then_loiter_and_guided_again_when_the_muav_returns(tmp_path_factory):
    # a 6 s partition with a 3 s VFT hold: the AUAVs loiter (their autopilots in LOITER, asked by the
    # companion), and fly the formation again when the MUAV is back
    d = tmp_path_factory.mktemp("hold")
    scn = d / "hold.toml"
    base = scenario_text("fixedwing", Row("x", "")).split("[failsafe]")[0]
    scn.write_text(base + "[links.node.muav]\nblackout_windows_s = [[26.0, 32.0]]\n\n[failsafe]\n"
                   "guided_timeout_s = 1.5\nsetpoint_repeat_s = 0.125\nvft_hold_s = 3.0\n")
    s = run([str(scn), "--out", str(d / "run"), "--quiet", "--no-plots", "--seed", "3", "--dt", "0.5",
             "--duration", "36"])
    assert s["status"] == "ok" and not s["collision"]
    r = load_run(d / "run")
    ev = r.events
    for u in range(1, 6):
        mine = [(e["kind"], e["time_s"], e.get("mode")) for e in ev if e.get("uav_id") == u]
        expired = [t for k, t, _ in mine if k == "vft-hold-expired"]
        restored = [t for k, t, _ in mine if k == "muav-restored"]
        # the last VFTs were those of 25.5 s (the cycle before the window): held until 25.5 + 3 s
        assert len(expired) == 1 and 25.5 + 3.0 < expired[0] <= 25.5 + 3.5, mine
        assert len(restored) == 1 and 32.0 <= restored[0] <= 32.5, mine
        # LOITER asked in the next cycle's autopilot check (it runs before the mesh waits)
        assert any(k == "mode-request" and m == "LOITER" and expired[0] <= t <= expired[0] + 0.5 for k, t, m in mine)
        assert any(k == "mode-request" and m == "GUIDED" and restored[0] <= t <= restored[0] + 1.0 for k, t, m in mine)
        ap = r.meta["autopilots"][str(u)]["mode_changes"]
        lo = [t for t, m, _ in ap if m == "LOITER"]
        gu = [t for t, m, _ in ap if m == "GUIDED" and t > 26.0]
        assert lo and expired[0] <= lo[0] <= expired[0] + 1.0, ap
        assert gu and restored[0] <= gu[0] <= restored[0] + 1.0, ap
