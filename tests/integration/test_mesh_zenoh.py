"""Real zenoh sessions on loopback: embedded router, clients, every payload over the wire,
garbage dropped and counted (never raised), liveliness loss of a killed process."""

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from companion.mesh import codec
from companion.mesh.keys import Keys
from companion.mesh.session import MeshNode, PresenceTracker, free_tcp_port, open_session, router_endpoint
from tests.unit.test_mesh_codec import _equal, messages

K = Keys("t1")


def _keys_for(m):
    if isinstance(m, codec.StateMsg):
        return K.state(m.uav_id)
    if isinstance(m, codec.ReportsMsg):
        return K.report(m.uav_id)
    if isinstance(m, codec.EchoMsg):
        return K.echo(m.uav_id)
    if isinstance(m, codec.VftsMsg):
        return K.vfts
    if isinstance(m, codec.ObstaclesMsg):
        return K.obstacle
    if isinstance(m, codec.TickMsg):
        return K.tick
    return K.world_done


@pytest.fixture()
def mesh():
    ep = router_endpoint(free_tcp_port())
    router = open_session("router", listen=[ep])
    a = MeshNode(K, open_session("client", connect=[ep]))
    b = MeshNode(K, open_session("client", connect=[ep]))
    yield ep, a, b
    a.close()
    b.close()
    router.close()


def _until_routed(publish_probe, arrived, timeout_s=10.0):
    """Publish a probe every 0.1 s until it arrives: a zenoh subscription reaches the publisher
    through the router only after a delay that grows with machine load, so a fixed sleep flakes."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        publish_probe()
        if _wait(arrived, 0.1):
            time.sleep(0.3)          # let any probes still in flight land before baselines are taken
            return True
    return False


def _settle(count, quiet_s=0.3, timeout_s=5.0):
    """Wait until ``count()`` has not changed for ``quiet_s`` (probes still in flight under load have
    landed) before a test takes its baselines; at most ``timeout_s``."""
    end = time.monotonic() + timeout_s
    last, since = count(), time.monotonic()
    while time.monotonic() < end:
        time.sleep(0.02)
        now = count()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return


def _wait(cond, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_every_payload_round_trips_over_zenoh_and_garbage_is_counted(mesh, rng):
    _, a, b = mesh
    got = []
    lock = threading.Lock()

    def cb(msg, key):
        with lock:
            got.append((key, msg))

    b.subscribe(f"{K.base}/**", cb)
    assert _until_routed(lambda: a.publish(K.tick, codec.TickMsg(1, 0.0, 1)), lambda: len(got) > 0)
    _settle(lambda: b.counter.received)     # a late probe must not land after the baselines
    with lock:
        got.clear()
    received0, dropped0 = b.counter.received, b.counter.dropped
    msgs = messages(rng)
    for m in msgs:
        a.publish(_keys_for(m), m)
    garbage = [b"", b"junk", codec.encode(msgs[0])[:-3], b"SWMZ\x01\x01" + bytes(30)]
    for g in garbage:
        a.put_raw(K.state(3), g)
    a.put_raw(K.state(4), codec.encode(msgs[0]))        # UAV 3's state on UAV 4's key
    a.put_raw(K.report(3), codec.encode(msgs[0]))       # a state on a report key
    assert _wait(lambda: len(got) >= len(msgs) and b.counter.dropped - dropped0 >= len(garbage) + 2)
    time.sleep(0.2)
    assert b.counter.received - received0 == len(msgs)
    assert b.counter.dropped - dropped0 == len(garbage) + 2
    assert b.callback_errors == 0
    for m, (key, r) in zip(msgs, got):
        assert key == _keys_for(m)
        _equal(m, r)


def test_callback_exception_is_counted_not_raised(mesh, rng):
    _, a, b = mesh

    def boom(msg, key):
        raise RuntimeError("boom")

    b.subscribe(K.tick, boom)
    assert _until_routed(lambda: a.publish(K.tick, codec.TickMsg(1, 0.1, 12)), lambda: b.callback_errors >= 1)
    n = b.callback_errors
    assert n == b.counter.received          # every delivered tick raised in the callback, each one counted
    a.publish(K.tick, codec.TickMsg(1, 0.2, 12))
    assert _wait(lambda: b.callback_errors == n + 1)


_CHILD = """
import sys, time
from companion.mesh.keys import Keys
from companion.mesh.session import MeshNode, open_session
n = MeshNode(Keys("t1"), open_session("client", connect=[sys.argv[1]]))
n.declare_alive("companion", 7)
print("ready", flush=True)
time.sleep(60)
"""


@contextlib.contextmanager
def _present_child(mesh):
    """A child process holding companion 7's liveliness token, seen present by a PresenceTracker."""
    ep, a, _ = mesh
    pres = PresenceTracker(K, a.session)
    child = subprocess.Popen([sys.executable, "-c", _CHILD, ep], stdout=subprocess.PIPE, text=True,
                             cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        assert child.stdout.readline().strip() == "ready"
        assert pres.wait_for("companion", [7], timeout_s=5.0)
        yield child, pres
    finally:
        child.send_signal(signal.SIGCONT)
        child.kill()
        child.wait()
        pres.close()


def _leave_time(pres):
    leave = [e for e in pres.events if e[1] == "leave" and e[3] == 7]
    assert leave, "no liveliness leave event"
    return leave[0][0]


@pytest.mark.sitl
def test_killed_process_liveliness_lost_within_one_second(mesh):
    with _present_child(mesh) as (child, pres):
        t_kill = time.monotonic()
        child.send_signal(signal.SIGKILL)
        assert pres.wait_gone("companion", 7, timeout_s=1.0), "liveliness loss not seen within 1 s"
        assert _leave_time(pres) - t_kill < 1.0
    assert pres.present("companion") == []


@pytest.mark.sitl
def test_hung_process_liveliness_lost_after_its_lease(mesh):
    """A stopped (hung) process keeps its socket open: it is seen as gone once its 1 s lease expires."""
    with _present_child(mesh) as (child, pres):
        child.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        assert pres.wait_gone("companion", 7, timeout_s=5.0), "hung process still present after 5 s"
        assert _leave_time(pres) - t0 < 3.0       # lease 1 s (+ the router's lease check period)
