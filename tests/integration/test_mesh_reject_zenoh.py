"""Issue 11 item 3 over real zenoh (in-process sessions, loopback router): a payload whose body
the receiver rejects is dropped, counted, and its (kind, cycle, sender) counts as absent in the
receiver's inbox at once - the wait does not stall for it; a header that does not match its key
is dropped without marking anything."""

import time

import numpy as np

from companion.mesh import codec
from companion.mesh.inbox import CycleInbox
from companion.mesh.keys import Keys
from companion.mesh.session import MeshNode, free_tcp_port, open_session, router_endpoint
from tests.integration.test_mesh_zenoh import _until_routed, _wait

K = Keys("rj1")


def test_a_rejected_body_is_absent_at_once_and_a_forged_header_marks_nothing():
    ep = router_endpoint(free_tcp_port())
    router = open_session("router", listen=[ep])
    tx = MeshNode(K, open_session("client", connect=[ep]))
    rx = MeshNode(K, open_session("client", connect=[ep]))
    box = CycleInbox()
    try:
        rx.subscribe(K.state("*"), lambda m, k: box.put("state", m.cycle, m.uav_id, m),
                     on_reject=lambda h, k, r: box.reject(h.inbox_kind, h.cycle, h.sender_id))
        probe = codec.StateMsg(9, 7, 0.0, np.zeros(3), np.zeros(3))
        assert _until_routed(lambda: tx.publish(K.state(9), probe), lambda: bool(box.get("state", 7)))
        box.forget_before(0)
        good = codec.encode(codec.StateMsg(2, 1, 0.5, np.zeros(3), np.ones(3)))
        bad = bytearray(codec.encode(codec.StateMsg(3, 1, 0.5, np.zeros(3), np.ones(3))))
        bad[codec.HEADER.size:codec.HEADER.size + 8] = np.float64(np.nan).tobytes()    # position x = NaN
        forged = bytearray(bad)
        forged[codec.SENDER_OFFSET:codec.SENDER_OFFSET + 2] = (4).to_bytes(2, "little")  # says UAV 4 ...
        dropped0 = rx.counter.dropped
        tx.put_raw(K.state(2), good)
        tx.put_raw(K.state(3), bytes(bad))
        tx.put_raw(K.state(5), bytes(forged))             # ... on UAV 5's key: dropped, not marked
        assert _wait(lambda: rx.counter.dropped >= dropped0 + 2, 10.0)
        t0 = time.monotonic()
        o = box.wait_outcome("state", 1, lambda: {2, 3}, timeout_s=10.0)
        assert time.monotonic() - t0 < 2.0
        assert o.complete and set(o.messages) == {2} and o.rejected == {3}
        o = box.wait_outcome("state", 1, lambda: {2, 4, 5}, timeout_s=0.2)
        assert o.timed_out and o.missing == {4, 5}            # the forgery marked neither 4 nor 5
        assert rx.counter.dropped == dropped0 + 2 and box.counters.rejected == 1
        assert rx.counter.reasons["state.position_enu_m"] >= 1
    finally:
        tx.close()
        rx.close()
        router.close()
