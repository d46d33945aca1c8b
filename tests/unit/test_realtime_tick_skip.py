"""Issue 12: a realtime MUAV / companion that fell behind the wall clock skips to the present TICK
instead of waiting for one its inbox dropped as too far ahead (it stayed out of step for good:
measured, MUAV 3 of 120 cycles with 107 TICKs dropped, load 60-80 on 2 cores). No process, no Zenoh:
the wait of :class:`companion.mesh.proc.MeshProcess` on a bare instance with its inbox."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from companion.mesh.inbox import MAX_CYCLES_AHEAD, CycleInbox
from companion.mesh.keys import Keys
from companion.mesh.lockstep import RateLimitedLog, WaitStats
from companion.mesh.messages import TickMsg
from companion.mesh.proc import MeshProcess

DT_S = 0.05


def _proc(clock: str = "realtime", skip: bool = True) -> MeshProcess:
    p = MeshProcess.__new__(MeshProcess)
    p.args = SimpleNamespace(clock=clock)
    p.scn = SimpleNamespace(dt_s=DT_S)
    p.inbox = CycleInbox()
    p.stop = threading.Event()
    p.keys = Keys("m")
    p.wait_stats, p._wlog = WaitStats(), RateLimitedLog()
    p._cycle_end, p._finished_by, p._raw_seen, p._delivered, p.latest = None, {}, {}, {}, {}
    p.rx_faults, p.now_s, p.ticks_skipped = None, 0.0, 0
    p.catch_up, p._newest_tick = {"cycles_skipped": 0, "catch_ups": 0}, None
    p.REALTIME_SKIP_AHEAD = skip
    return p


def _tick(p: MeshProcess, k: int) -> None:
    p.inbox.put("tick", k, 0, TickMsg(k, k * 0.5, 60))


def test_newest_offered_counts_ticks_dropped_as_too_far_ahead():
    ib = CycleInbox()
    assert ib.newest_offered("tick") is None
    ib.put("tick", 3, 0, TickMsg(3, 1.5, 60))
    assert not ib.put("tick", MAX_CYCLES_AHEAD + 5, 0, TickMsg(MAX_CYCLES_AHEAD + 5, 9.0, 60))   # dropped
    assert ib.newest_offered("tick") == MAX_CYCLES_AHEAD + 5 and ib.newest_offered("state") is None


def test_behind_in_real_time_it_skips_to_the_newest_stored_tick():
    p = _proc()
    for k in range(1, 6):
        _tick(p, k)
    t = p.wait_tick(1, timeout_s=2.0)
    assert t is not None and t.cycle == 5 and p.ticks_skipped == 4
    assert p.inbox.get("tick", 1) == {}              # the stale cycles are forgotten


def test_a_dropped_tick_is_not_waited_for_the_next_one_is_taken():
    p = _proc()
    p.forget_before(1)
    far = 1 + MAX_CYCLES_AHEAD + 3                   # beyond the inbox window: dropped on arrival
    _tick(p, far)
    assert p.inbox.get("tick", far) == {}
    threading.Timer(0.2, _tick, (p, far + 1)).start()    # the world's next TICK, after the window moved
    t0 = time.monotonic()
    t = p.wait_tick(1, timeout_s=5.0)
    assert t is not None and t.cycle == far + 1 and p.ticks_skipped == far - 0
    assert time.monotonic() - t0 < 4.0


def test_in_step_no_skip_and_the_wait_stays_bounded():
    p = _proc()
    _tick(p, 1)
    assert p.wait_tick(1, timeout_s=1.0).cycle == 1 and p.ticks_skipped == 0
    t0 = time.monotonic()
    assert p.wait_tick(2, timeout_s=0.3) is None     # nothing comes: None after the bound
    assert time.monotonic() - t0 < 1.5


def test_lockstep_and_the_world_never_skip():
    for p in (_proc("lockstep"), _proc("realtime", skip=False)):
        for k in range(1, 4):
            _tick(p, k)
        assert p.wait_tick(1, timeout_s=1.0).cycle == 1 and p.ticks_skipped == 0
