"""Fuzz of live processes (scripts/fuzz_links.py at 5 000 + 5 000): malformed MAVLink into a real
`skyweave sitl` over UDP and malformed Zenoh payloads into a flying lockstep mission (MUAV, world,
companions, launcher) and into each companion's MAVLink link: zero crashes, every input counted
by the process that received it, and the fuzzed mission flies exactly as the same mission unfuzzed."""

from __future__ import annotations

import pytest

from sitl.fuzz import fuzz_sitl
from sitl.mission.fuzz import format_table, fuzz_mission

pytestmark = pytest.mark.sitl

N = 5000


def test_mavlink_fuzz_into_live_autopilot_zero_crashes_every_datagram_counted():
    r = fuzz_sitl(N, seed=11, model="kinematic", progress=False)
    d = r.detail
    assert r.crashes == 0 and d["exit_code"] == 0 and d["counters"]["handler_ex"] == 0, d
    assert r.received == N                                  # every datagram reached the process's counters
    assert r.dropped + r.accepted - r.extra == N            # ... and each is dropped or accepted
    assert d["rx_dgrams"] == N + d["health_dgrams"]
    # every wrong-target frame was refused for its target (plus random garbage_fields ones)
    assert d["counters"]["wrong_tgt"] >= d["by_class"]["wrong_ids"]
    # frame-level garbage: no message came out of more datagrams than the frame-invalid classes
    frame_bad = sum(d["by_class"][k] for k in ("truncated", "bad_crc", "wrong_length", "bad_flags", "unknown_msgid"))
    assert d["rx_dgrams_no_msg"] >= frame_bad
    # after the flood it still flies GUIDED, armed, takes setpoints and answers a PARAM_SET
    assert d["health"] == {"param_echoed": True, "heartbeat": True, "guided": True, "armed": True, "acks": 2}


def test_zenoh_and_companion_link_fuzz_into_flying_mission_zero_crashes_every_input_counted(tmp_path):
    import numpy as np

    from sitl.mission.launcher import run

    rows, diag = fuzz_mission(N, seed=11, uavs=2, duration_s=60.0, out=tmp_path / "mission", progress=False,
                              link_frames=N // 2)
    print(format_table(rows))
    assert diag["fuzzer_error"] is None and diag["link_fuzzer_error"] is None, diag
    assert diag["status"] == "ok" and diag["lost_uavs"] == [], diag
    assert diag["fuzz_sent"] == N and diag["observer_invalid"] == N and diag["fence_ok"], diag
    assert diag["codec_accepted_mutations"] == {}
    mesh = [r for r in rows if r.target.endswith("(zenoh)")]
    links = [r for r in rows if "MAVLink link" in r.target]
    assert len(mesh) == 5 and len(links) == 2
    for r in mesh:
        assert r.crashes == 0, r
        assert r.sent > 0 and r.dropped == r.sent and r.accepted == 0, r
    for r in links:
        assert r.crashes == 0 and r.sent == N // 2, r
        assert r.received == r.sent and r.dropped + r.accepted == r.sent, r        # every datagram counted
        # accepted = well-formed frames that carry the autopilot's system id by chance (random sender ids)
        assert r.accepted <= 0.002 * r.sent, r
        rej = r.detail["rejected"]
        # the default link is signed: what does not start with a signed MAVLink 2 header (garbage, spoofed
        # unsigned frames from other senders or with NaN / inf fields) is dropped before parsing (not_signed);
        # what does (mutated frames) by the signature check (undecodable: bad_data) or the sender check
        assert rej["not_signed"] > 0.5 * r.sent, r
    # none of it changed the flight: bit-identical to the same mission without any fuzz
    s = run(["fixedwing", "--out", str(tmp_path / "nominal"), "--quiet", "--no-plots", "--seed", "11", "--uavs", "2",
             "--allow-unobservable", "--duration", "60", "--mission", "fz11"])
    assert s["status"] == "ok"
    for u in (1, 2):
        a, b = np.load(tmp_path / "nominal" / f"uav{u}.npz"), np.load(tmp_path / "mission" / f"uav{u}.npz")
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"uav{u} {k}")


def test_realtime_mission_fuzz_liveness_probe_sees_every_process_and_every_input_is_counted(tmp_path):
    """The realtime variant (issue 13's liveness measure): the independent probe process records
    every process's periodic outputs against the TICK schedule; the receivers' counters account for
    every fuzz payload against the valid messages the probe saw. Stall counts are load-dependent
    figures for the benchmark page, not asserted here."""
    rows, diag = fuzz_mission(2000, seed=12, uavs=2, duration_s=15.0, out=tmp_path / "rt", progress=False,
                              link_frames=1000, clock="realtime", model="kinematic", burst=100)
    assert diag["fuzzer_error"] is None and diag["link_fuzzer_error"] is None and diag["probe_error"] is None, diag
    assert diag["status"] == "ok" and diag["fuzz_sent"] == 2000 and diag["fence_ok"], diag
    assert sum(diag["fuzz_by_key"].values()) == 2000 and diag["probe_invalid_by_key"] == diag["fuzz_by_key"]
    for r in rows:
        if r.target.endswith("(zenoh)"):
            assert r.crashes == 0 and r.dropped == r.sent > 0 and r.accepted == 0, r
        else:
            assert r.crashes == 0 and r.sent == 1000 and r.accepted == 0, r
            assert r.detail["unsigned_admitted"] <= 0, r.detail       # signed link: nothing unsigned admitted
    live = diag["liveness"]
    assert set(live) == {"companion1", "companion2", "muav", "world", "launcher"}
    assert live["launcher"]["tick"]["outputs"] == diag["cycles"] == 30
    for proc, outs in live.items():
        for label, r in outs.items():
            assert r["scheduled"] > 0 and r["outputs"] > 0, (proc, label, r)
