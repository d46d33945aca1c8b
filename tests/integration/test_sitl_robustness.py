"""Bad input against a live SITL process: >= 10 000 malformed frames, all counted, none fatal.

Random datagrams, truncated and corrupted MAVLink frames, wrong target system,
NaN and out-of-range setpoint fields, garbage on the lockstep port. The
process keeps flying the last good setpoint and keeps answering.
"""

from __future__ import annotations

import math
import socket

import pytest

from sitl.client import SitlProcess, connect_lockstep
from sitl.mavlink_surface import COUNTER_NAMES, mavlink, roll_pitch_yaw_to_quaternion

pytestmark = pytest.mark.sitl

BATCH = 100  # datagrams between two lockstep grants (fits the socket buffer)


def _frames(sysid: int):
    g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    q = roll_pitch_yaw_to_quaternion(math.radians(20), math.radians(3), 0.0)

    def pack(m):
        return bytes(m.pack(g))

    good_sp = pack(g.set_attitude_target_encode(0, sysid, 1, 7, q, 0, 0, 0, 0.5))
    arm_other = pack(g.command_long_encode(42, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    sp_other = pack(g.set_attitude_target_encode(0, 42, 1, 7, q, 0, 0, 0, 0.5))
    nan = float("nan")
    nan_sp = [pack(g.set_attitude_target_encode(0, sysid, 1, 7, q, 0, 0, 0, nan)),
              pack(g.set_attitude_target_encode(0, sysid, 1, 7, [nan, 0, 0, 0], 0, 0, 0, 0.5)),
              pack(g.set_attitude_target_encode(0, sysid, 1, 7, q, 0, 0, 0, float("inf")))]
    range_sp = [pack(g.set_attitude_target_encode(0, sysid, 1, 7, q, 0, 0, 0, 5.0)),
                pack(g.set_attitude_target_encode(0, sysid, 1, 7, q, 0, 0, 0, -1.0)),
                pack(g.set_attitude_target_encode(0, sysid, 1, 7, [3.0, 0, 0, 0], 0, 0, 0, 0.5)),
                pack(g.set_attitude_target_encode(0, sysid, 1, 7, [0.0, 0, 0, 0], 0, 0, 0, 0.5))]
    return good_sp, [arm_other, sp_other], nan_sp, range_sp


def test_ten_thousand_malformed_frames_are_counted_and_harmless(rng):
    proc = SitlProcess(extra_args=["--armed", "--param", "SR_ATTITUDE=50"]).start()
    try:
        c = connect_lockstep(proc)
        assert c.set_mode("GUIDED").result == 0
        good_sp, wrong, nan_sp, range_sp = _frames(proc.sysid)
        # the kinds of bad input, with how many of each (10 000 in all)
        plan = (["random"] * 2500 + ["truncated"] * 1500 + ["corrupted"] * 1500 + ["wrong_target"] * 1500
                + ["nan"] * 1000 + ["range"] * 1000 + ["lockstep"] * 1000)
        order = rng.permutation(len(plan))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        valid = [good_sp] + wrong + nan_sp + range_sp
        sent_good = 0
        try:
            for b0 in range(0, len(order), BATCH):
                sock.sendto(good_sp, ("127.0.0.1", proc.port))
                sent_good += 1
                for idx in order[b0:b0 + BATCH]:
                    kind = plan[idx]
                    if kind == "random":
                        data = rng.bytes(int(rng.integers(1, 281)))
                    elif kind == "truncated":
                        f = valid[int(rng.integers(len(valid)))]
                        data = f[: int(rng.integers(1, len(f)))]
                    elif kind == "corrupted":
                        b = bytearray(valid[int(rng.integers(len(valid)))])
                        b[int(rng.integers(1, len(b)))] ^= int(rng.integers(1, 256))
                        data = bytes(b)
                    elif kind == "wrong_target":
                        data = wrong[int(rng.integers(len(wrong)))]
                    elif kind == "nan":
                        data = nan_sp[int(rng.integers(len(nan_sp)))]
                    elif kind == "range":
                        data = range_sp[int(rng.integers(len(range_sp)))]
                    else:
                        data = rng.bytes(int(rng.integers(1, 64)))
                    port = proc.lockstep_port if kind == "lockstep" else proc.port
                    sock.sendto(data, ("127.0.0.1", port))
                c.step(1)
                assert proc.alive()
        finally:
            sock.close()
        # still flying the good setpoint, still answering
        c.run_for(2.0, 12, each=lambda c: c.attitude_target(math.radians(20), math.radians(3), 0.5))
        assert proc.alive()
        assert c.mode_name() == "GUIDED" and c.last["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert abs(math.degrees(c.last["ATTITUDE"].roll) - 20.0) < 3.0
        pv = c.set_param("GUID_TIMEOUT", 2.0)
        assert pv is not None and pv.param_value == pytest.approx(2.0)
        c.conn.mav.command_long_send(proc.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                     mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT, 0, 0, 0, 0, 0, 0)
        got = {}
        while len(got) < len(COUNTER_NAMES):
            m = c.wait("NAMED_VALUE_INT", timeout_s=5.0)
            assert m is not None, got
            got[m.name] = m.value
        n = {k: plan.count(k) for k in set(plan)}
        assert got["wrong_tgt"] == n["wrong_target"]
        assert got["bad_setpt"] == n["nan"] + n["range"]
        assert got["ls_bad"] == n["lockstep"]
        assert got["bad_frames"] + got["trunc"] >= 0.99 * (n["random"] + n["truncated"] + n["corrupted"])
        assert got["handler_ex"] == 0
        # the good setpoints were all taken (1 per batch + the 2 s of flight + none of the bad ones)
        assert got["setpoints"] == sent_good + 20
        c.close()
    finally:
        proc.stop()
        proc.cleanup()
    assert proc.proc.returncode == 0


def test_lockstep_resend_is_idempotent_and_lost_done_recovers():
    """A repeated GRANT (the coordinator's resend after a lost DONE) never steps twice."""
    from sitl import clock

    proc = SitlProcess(model="jsbsim").start()
    try:
        c = connect_lockstep(proc)  # has granted 1 step
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(5.0)
        try:
            addr = ("127.0.0.1", proc.lockstep_port)
            grant = clock.encode_grant(1000, 12)
            dones = []
            for _ in range(3):  # the same seq three times
                sock.sendto(grant, addr)
                dones.append(clock.decode(sock.recv(100)))
            assert all(isinstance(d, clock.Done) and d.seq == 1000 for d in dones)
            assert dones[0].step_count == dones[1].step_count == dones[2].step_count == 1 + 12
            sock.sendto(clock.encode_grant(1001, 5), addr)
            assert clock.decode(sock.recv(100)).step_count == 1 + 12 + 5
        finally:
            sock.close()
        c.close()
    finally:
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    assert st["steps"] == 18 and st["lockstep_duplicates"] == 2


def test_realtime_process_survives_a_burst_of_garbage(rng):
    """Realtime clock: 10 000 datagrams as fast as we can send them (the kernel may drop some)."""
    proc = SitlProcess(clock="realtime").start()
    try:
        from sitl.client import SitlClient

        c = SitlClient(proc.port, sysid=proc.sysid, timeout_s=20.0)
        hb = None
        for _ in range(60):  # the process needs a moment to bind: say hello until it answers
            c.hello()
            hb = c.wait("HEARTBEAT", timeout_s=0.5)
            if hb is not None:
                break
        assert hb is not None
        good_sp, wrong, nan_sp, range_sp = _frames(proc.sysid)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for i in range(10_000):
                if i % 3 == 0:
                    data = rng.bytes(int(rng.integers(1, 281)))
                elif i % 3 == 1:
                    b = bytearray(nan_sp[i % len(nan_sp)])
                    b[int(rng.integers(1, len(b)))] ^= 0x5A
                    data = bytes(b)
                else:
                    data = wrong[i % len(wrong)]
                sock.sendto(data, ("127.0.0.1", proc.port))
        finally:
            sock.close()
        assert proc.alive()
        pv = c.set_param("WP_LOITER_RAD", 90.0, timeout_s=10.0)
        assert pv is not None and pv.param_value == pytest.approx(90.0)
        assert c.wait("HEARTBEAT", timeout_s=5.0) is not None
        c.close()
    finally:
        proc.stop()
    st = proc.stats()
    proc.cleanup()
    assert proc.proc.returncode == 0
    c_ = st["counters"]
    assert c_["handler_ex"] == 0 and c_["wrong_tgt"] > 0 and c_["bad_frames"] + c_["trunc"] > 0
