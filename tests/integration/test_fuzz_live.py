"""Fuzz with a liveness probe (issue 13 must-show, the sitl tier's short version of
`scripts/fuzz_links.py --live-mavlink 100000 --lockstep 100000`): 2 000 unsigned / forged datagrams
into a SIGNED realtime SITL's MAVLink port and into an HMAC-authenticated lockstep port while an
independent probe thread asks valid authenticated questions every 20 ms. Properties: 0 crashes,
0 unauthenticated frames acted on, the vehicle still GUIDED + armed, the probe answered after the
flood (liveness). The latencies and stalls are printed, not asserted (tests assert no wall-clock
times; on the shared machine even the probe alone stalls: see the control column)."""

from __future__ import annotations

import pytest

from sitl.fuzz_live import format_live_table, fuzz_lockstep_live, fuzz_sitl_live

pytestmark = pytest.mark.sitl
N = 2000


def test_signed_sitl_mavlink_fuzz_with_liveness_probe():
    r = fuzz_sitl_live(N, seed=7, rate_hz=250.0, baseline_s=2.0, give_up_s=10.0)
    print(format_live_table([r]), r.detail)
    d = r.detail
    assert r.sent == N and r.crashes == 0 and d["exit_code"] == 0, d
    assert r.unauth_accepted == 0 and d["signing"]["sig_ok"] <= d["probe_signed_sent"], d
    assert d["signing"]["unsig_rej"] > 0 and d["armed"] is True and d["mode"] in (15, "GUIDED"), d
    assert d["probe_error"] is None and r.probe["asked"] > 0 and d["answered_after"], (r.probe, d)


def test_authenticated_lockstep_fuzz_with_liveness_probe():
    r = fuzz_lockstep_live(N, seed=7, rate_hz=500.0, baseline_s=2.0, give_up_s=10.0)
    print(format_live_table([r]), r.detail)
    d = r.detail
    assert r.sent == N and r.crashes == 0 and d["exit_code"] == 0, d
    # exactly the probe's grants ran: not one forged, wrong-key, bit-flipped or replayed GRANT stepped it
    assert r.unauth_accepted == 0 and d["steps_run"] == d["steps_granted"] == d["done_step_count"], d
    assert d["lockstep_unauth"] > 0 and d["lockstep_replays"] > 0, d
    assert d["probe_error"] is None and r.probe["asked"] > 0 and d["done_step_count"] is not None, r.probe
