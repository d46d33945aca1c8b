"""Lockstep with several participants: two SITL processes under one coordinator (the mission's shape)."""

from __future__ import annotations

import math
import time

import pytest

from sitl.client import SitlClient, SitlProcess
from sitl.clock import LockstepCoordinator
from sitl.mavlink_surface import mavlink

pytestmark = pytest.mark.sitl


def test_two_instances_advance_together_under_one_coordinator():
    procs = [SitlProcess(instance=i, extra_args=["--armed"]).start() for i in (0, 1)]
    clients = []
    try:
        clients = [SitlClient(p.port, sysid=p.sysid, timeout_s=20.0) for p in procs]
        for c in clients:  # bounded wait until each answers
            deadline = time.monotonic() + 30.0
            while c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                            timeout_s=0.5) is None:
                assert time.monotonic() < deadline, "SITL did not answer"
                c.hello()
            assert c.set_mode("GUIDED").result == mavlink.MAV_RESULT_ACCEPTED
        with LockstepCoordinator([("127.0.0.1", p.lockstep_port) for p in procs], timeout_s=10.0) as coord:
            banks = (math.radians(25), math.radians(-25))
            for _ in range(50):  # 5 s in grants of 12 steps
                for c, b in zip(clients, banks):
                    c.attitude_target(b, math.radians(3), 0.5)
                done = coord.step(12)
                for c in clients:
                    c.drain()
            counts = {d.step_count for d in done.values()}
            assert counts == {50 * 12}, done  # nobody ran ahead
        for c, p, b in zip(clients, procs, banks):
            hb = c.last["HEARTBEAT"]
            assert hb.get_srcSystem() == p.sysid and hb.custom_mode == 15
            assert math.copysign(1.0, c.last["ATTITUDE"].roll) == math.copysign(1.0, b)
            assert abs(c.last["ATTITUDE"].roll - b) < math.radians(3)
    finally:
        for c in clients:
            c.close()
        for p in procs:
            p.stop()
            p.cleanup()


def test_lockstep_process_without_coordinator_exits_after_idle_timeout():
    """No orphan: a lockstep process nobody grants steps to exits by itself (bounded wait)."""
    proc = SitlProcess(idle_timeout_s=1.0).start()
    try:
        proc.proc.wait(timeout=30.0)
    finally:
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    assert proc.proc.returncode == 0 and st["exit_reason"] == "lockstep idle timeout" and st["steps"] == 0
