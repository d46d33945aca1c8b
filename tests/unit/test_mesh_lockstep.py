"""Lockstep cannot deadlock on the inbox (issue 11 item 3; issue 13 items 5, 6 and rows 7, 12):
rejected payloads and skipped messages are absent, not waited for; waits are bounded and name
what they lacked; the inbox keeps a bounded number of future cycles."""

import logging
import threading
import time
from types import SimpleNamespace

import numpy as np

from companion.mesh import codec
from companion.mesh.inbox import MAX_CYCLES_AHEAD, CycleInbox
from companion.mesh.keys import Keys
from companion.mesh.lockstep import FINISHED_BY, RateLimitedLog, WaitStats, budget_left_s, describe, missing_dones
from companion.mesh.session import MeshNode
from tests.unit.test_mesh_bounds import SAMPLES

K = Keys("m1")


def test_a_rejected_sender_is_absent_at_once_not_waited_for():
    box = CycleInbox()
    box.put("state", 3, 1, "s1")
    box.reject("state", 3, 2)
    t0 = time.monotonic()
    o = box.wait_outcome("state", 3, lambda: {1, 2}, timeout_s=5.0)
    assert time.monotonic() - t0 < 1.0                 # no timeout: 2 is known to be absent
    assert o.complete and not o.timed_out and o.messages == {1: "s1"}
    assert o.rejected == {2} and o.missing == frozenset()
    assert box.get("state", 3) == {1: "s1"} and box.counters.rejected == 1
    box.put("state", 3, 2, "s2")                       # a valid copy replaces the mark
    assert box.get("state", 3) == {1: "s1", 2: "s2"}
    box.reject("state", 3, 2)                          # ... and a later mark does not remove it
    assert box.get("state", 3)[2] == "s2"


def test_a_sender_that_finished_the_cycle_without_the_message_is_skipped():
    """Row 7: the MUAV publishes no VFTs in a cycle in which no STATE reached it (delayed), then
    its DONE: the companions' VFT waits end with the DONE instead of timing out."""
    box = CycleInbox()
    fin = FINISHED_BY["vfts0"]
    threading.Timer(0.05, lambda: box.put(fin, 0, 1, "done")).start()
    t0 = time.monotonic()
    o = box.wait_outcome("vfts0", 0, lambda: {1}, timeout_s=5.0, finished_by=fin)
    assert time.monotonic() - t0 < 1.0
    assert o.complete and o.skipped == {1} and o.messages == {}
    # a DONE that lists the kind (it overtook the message on another key) is no reason to stop waiting
    done = codec.DoneMsg("muav", 1, 2, 1.0, ("vfts0", "obstacle"))
    box.put(fin, 2, 1, done)
    o = box.wait_outcome("vfts0", 2, lambda: {1}, timeout_s=0.1, finished_by=fin)
    assert o.timed_out and o.missing == {1}
    threading.Timer(0.05, lambda: box.put("vfts0", 2, 1, "v")).start()
    o = box.wait_outcome("vfts0", 2, lambda: {1}, timeout_s=5.0, finished_by=fin)
    assert o.complete and o.messages == {1: "v"} and not o.skipped
    o = box.wait_outcome("vfts1", 2, lambda: {1}, timeout_s=5.0, finished_by=fin)
    assert o.complete and o.skipped == {1}          # not listed: skipped at once
    # a rejected DONE does not end anything (only a valid one says "nothing more is coming")
    box.reject(fin, 1, 1)
    o = box.wait_outcome("vfts0", 1, lambda: {1}, timeout_s=0.1, finished_by=fin)
    assert not o.complete and o.timed_out and o.missing == {1}


def test_a_wait_is_bounded_and_names_the_missing_senders_and_keys():
    box = CycleInbox()
    box.forget_before(12)
    box.put("state", 12, 1, "s1")
    t0 = time.monotonic()
    o = box.wait_outcome("state", 12, lambda: {1, 3, 4}, timeout_s=0.2)
    dt = time.monotonic() - t0
    assert 0.15 < dt < 2.0, dt
    assert o.timed_out and not o.complete and o.missing == {3, 4} and o.messages == {1: "s1"}
    text = describe(K, o)
    assert "state cycle 12" in text and "3 (skyweave/m1/uav/3/state)" in text and "4 (skyweave/m1/uav/4/state)" in text
    stats = WaitStats()
    stats.note(o, K)
    assert stats.timed_out == 1 and stats.absent_missing == {"state:3": 1, "state:4": 1}
    assert stats.as_dict()["last_timeout"].startswith("state cycle 12")
    # the tick and the MUAV's keys are named too
    o = box.wait_outcome("tick", 13, lambda: {0}, timeout_s=0.0)
    assert "0 (skyweave/m1/clock/tick)" in describe(K, o)
    o = box.wait_outcome("obstacle", 13, lambda: {1}, timeout_s=0.0)
    assert "(skyweave/m1/muav/obstacle)" in describe(K, o)
    assert missing_dones(K, [("companion", 7), ("muav", 1)]) == \
        "[companion 7 (skyweave/m1/uav/7/done), muav 1 (skyweave/m1/muav/done)]"


def test_the_cycle_budget_is_shared_by_its_waits():
    assert budget_left_s(None, None, 15.0) == 15.0           # before the first TICK
    assert budget_left_s(time.monotonic() + 100.0, 0.3, 15.0) == 0.3    # an explicit (realtime) timeout
    left = budget_left_s(time.monotonic() + 2.0, None, 15.0)
    assert 1.5 < left <= 2.0
    assert budget_left_s(time.monotonic() - 1.0, None, 15.0) == 0.0     # spent: return what is there


def test_an_insider_publishing_50000_future_cycles_is_bounded_and_loses_nothing_current():
    """Row 12: UAV 3's own credentials, STATE for 50 000 future cycles. Memory (entries) stays
    bounded by MAX_CYCLES_AHEAD; every current cycle's messages of the others are kept."""
    box = CycleInbox()
    floor = 100
    box.forget_before(floor)
    for c in range(floor + 1, floor + 50_001):
        box.put("state", c, 3, c)
    assert box.entries() == MAX_CYCLES_AHEAD
    assert box.counters.future_dropped == 50_000 - MAX_CYCLES_AHEAD
    assert box.counters.as_dict()["dropped_by_kind"] == {"state": 50_000 - MAX_CYCLES_AHEAD}
    for k in range(floor, floor + 3):          # the mission goes on: nothing of cycle k is lost
        for u in (1, 2, 4, 5):
            assert box.put("state", k, u, (u, k))
        got, ok = box.wait("state", k, lambda: {1, 2, 4, 5}, 1.0)
        assert ok and {u: m for u, m in got.items() if u != 3} == {u: (u, k) for u in (1, 2, 4, 5)}
        box.forget_before(k + 1)
    assert box.entries() <= MAX_CYCLES_AHEAD + 4
    # senders per (kind, cycle) are bounded too (an insider on a key without an id in it)
    small = CycleInbox(max_senders=4)
    for s in range(100):
        small.put("vfts0", 0, s, s)
    assert small.entries() == 4 and small.counters.crowd_dropped == 96


def test_rate_limited_log_logs_once_per_window_and_counts_the_rest(caplog):
    lg = RateLimitedLog(logging.getLogger("test.ratelimit"), every_s=60.0)
    with caplog.at_level(logging.WARNING, logger="test.ratelimit"):
        n = sum(lg.warn("timeout state", f"line {i}") for i in range(100))
        lg.warn("timeout echo", "other")
    assert n == 1
    assert [r.getMessage() for r in caplog.records] == ["line 0", "other"]


# ------------------------------------------------------------------ MeshNode: reject with a readable header
class _Session:
    def __init__(self):
        self.handlers = {}
        self.sent = []

    def declare_publisher(self, key, **kw):
        return SimpleNamespace(put=lambda data: self.sent.append((key, data)), undeclare=lambda: None)

    def declare_subscriber(self, key, handler):
        self.handlers[key] = handler
        return SimpleNamespace(undeclare=lambda: None)


def _sample(key, data):
    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: data))


def test_node_reports_a_rejected_body_with_its_header_but_not_a_forged_header():
    sess = _Session()
    node = MeshNode(K, sess)
    got, rejected = [], []
    node.subscribe(K.state("*"), lambda m, k: got.append(m), on_reject=lambda h, k, r: rejected.append((h, k, r)))
    h = sess.handlers[K.state("*")]
    good = codec.encode(codec.StateMsg(3, 7, 0.7, np.zeros(3), np.ones(3)))
    h(_sample(K.state(3), good))
    assert len(got) == 1 and not rejected
    bad = bytearray(good)
    bad[codec.HEADER.size:codec.HEADER.size + 8] = np.float64(1e9).tobytes()      # position beyond 1e7
    h(_sample(K.state(3), bytes(bad)))
    assert len(rejected) == 1
    hdr, key, reason = rejected[0]
    assert (hdr.inbox_kind, hdr.cycle, hdr.sender_id) == ("state", 7, 3) and key == K.state(3)
    assert "state.position_enu_m" in reason
    h(_sample(K.state(4), bytes(bad)))           # header says UAV 3 on UAV 4's key: dropped, not marked
    h(_sample(K.state(3), b"garbage"))           # no header: dropped, not marked
    assert len(rejected) == 1 and node.counter.dropped == 3 and node.counter.received == 1


def test_inbox_kind_of_a_header_is_the_decoded_messages_kind():
    from companion.mesh.proc import kind_of

    for msg in SAMPLES.values():
        data = codec.encode(msg)
        assert codec.read_header(data).inbox_kind == kind_of(codec.decode(data))


def test_node_remembers_what_it_published_for_the_done_manifest():
    sess = _Session()
    node = MeshNode(K, sess)
    ft = SAMPLES["vfts"]
    node.publish(K.vfts, codec.VftsMsg(1, 5, ft.targets, slot=codec.SLOT_NOW))
    node.publish(K.vfts, codec.VftsMsg(1, 5, ft.targets, slot=codec.SLOT_AHEAD))
    node.publish(K.vfts, codec.VftsMsg(1, 6, ft.targets, slot=codec.SLOT_NOW))
    assert node.take_sent(5) == ("vfts0", "vfts1")
    assert node.take_sent(5) == ()                   # taken
    assert node.take_sent(6) == ("vfts0",)
    done = codec.decode(codec.encode(codec.DoneMsg("muav", 1, 5, 2.5, ("vfts0", "vfts1"))))
    assert done.sent_kinds == ("vfts0", "vfts1")
    for c in range(100):                             # never taken (the launcher's ticks): bounded
        node.publish(K.tick, codec.TickMsg(c, 0.5 * c, 60))
    assert len(node._sent) <= 16


def test_muav_rows_are_merged_by_time_when_it_skipped_cycles():
    """The MUAV keeps no row for a cycle without STATEs (row 7: cycle 0 under a delay): its rows
    must land on their own cycles, not shifted one cycle early."""
    from sitl.mission.mesh_record import _rows_at

    t = 0.5 * np.arange(6)
    rows, keep = _rows_at(t, np.array([0.5, 1.0, 2.0, 9.0]))
    assert rows[keep].tolist() == [1, 2, 4] and keep.tolist() == [True, True, True, False]
    rows, keep = _rows_at(t, np.zeros(0))
    assert len(rows) == 0 and not keep.any()


def test_node_refuses_to_publish_on_a_key_its_receivers_would_reject():
    import pytest

    node = MeshNode(K, _Session())
    st = codec.StateMsg(3, 1, 0.5, np.zeros(3), np.ones(3))
    node.publish(K.state(3), st)
    with pytest.raises(codec.CodecError, match="payload says sender 3"):
        node.publish(K.state(4), st)
    with pytest.raises(codec.CodecError, match="carries 'report'"):
        node.publish(K.report(3), st)
    node.publish(f"{K.base}/uav/3/truth", st)        # outside the key scheme (the SITL referee's): not checked
