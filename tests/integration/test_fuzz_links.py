"""Fuzz of live processes (scripts/fuzz_links.py at 5 000 + 5 000): malformed MAVLink into a real
`skyweave sitl` over UDP and malformed Zenoh payloads into a flying lockstep mission (MUAV, world,
companions, launcher): zero crashes, every input counted by the process that received it."""

from __future__ import annotations

import pytest

from companion.mission.fuzz import format_table, fuzz_mission
from sitl.fuzz import fuzz_sitl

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


def test_zenoh_fuzz_into_flying_mission_zero_crashes_every_payload_counted(tmp_path):
    rows, diag = fuzz_mission(N, seed=11, uavs=2, duration_s=60.0, out=tmp_path / "mission", progress=False)
    print(format_table(rows))
    assert diag["fuzzer_error"] is None, diag
    assert diag["status"] == "ok" and diag["lost_uavs"] == [], diag
    assert diag["fuzz_sent"] == N and diag["observer_invalid"] == N and diag["fence_ok"], diag
    assert diag["codec_accepted_mutations"] == {}
    for r in rows:
        assert r.crashes == 0, r
        assert r.sent > 0 and r.dropped == r.sent and r.accepted == 0, r
