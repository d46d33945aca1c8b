"""MAVLink 2 signing against a live SITL process (``--signing-key``), over UDP on loopback.

Issue 8 "What it must show": 100 % of unsigned or wrong-key SET_ATTITUDE_TARGET and
COMMAND_LONG rejected, 0 valid ones rejected. The attacker spoofs the companion's own
system/component ids and link id, and the wrong-key frames carry a far-future timestamp
(so a gate that recorded timestamps before checking signatures would lock the valid
stream out afterwards).
"""

from __future__ import annotations

import math
import socket
import time

import pytest

from companion.signing import generate_key, signing_timestamp, write_key
from sitl.clock import LockstepCoordinator
from sitl.client import GCS_COMPID, GCS_SYSID, SitlProcess, connect_lockstep
from sitl.mavlink_surface import (
    MODE_GUIDED,
    SUPPORTED_MODES,
    mavlink,
    roll_pitch_yaw_to_quaternion,
)

pytestmark = pytest.mark.sitl

N_EACH = 200          #: messages of each kind (unsigned / wrong key / valid) x (setpoint / command)
BATCH = 100           #: datagrams between two lockstep grants (fits the socket buffer)


def _attack_frames(sysid: int, key: bytes | None) -> list[bytes]:
    """N_EACH SET_ATTITUDE_TARGET + N_EACH COMMAND_LONG (mode change / disarm) + a few SET_MODE and
    PARAM_SET, unsigned (key None) or signed with ``key``, spoofing the client's ids."""
    g = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    if key is not None:
        g.signing.secret_key = key
        g.signing.sign_outgoing = True
        g.signing.link_id = 1
        g.signing.timestamp = signing_timestamp(time.time()) + 10**9     # far future
    q = roll_pitch_yaw_to_quaternion(math.radians(40), math.radians(-10), 0.0)
    out = []
    for k in range(N_EACH):
        out.append(g.set_attitude_target_encode(k, sysid, 1, 7, q, 0, 0, 0, 0.0))
        if k % 2:
            out.append(g.command_long_encode(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 0, 0, 0, 0, 0))
        else:
            out.append(g.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                             0, 0, 0, 0, 0))
    for _ in range(20):
        out.append(g.set_mode_encode(sysid, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0))
        out.append(g.param_set_encode(sysid, 1, b"GUID_TIMEOUT", 0.5, mavlink.MAV_PARAM_TYPE_REAL32))
    return [bytes(m.pack(g)) for m in out]


def test_unsigned_and_wrong_key_rejected_valid_accepted(tmp_path):
    key = generate_key()
    key_file = write_key(tmp_path / "uav0.key", key)
    proc = SitlProcess(model="kinematic", extra_args=["--armed", "--signing-key", str(key_file),
                                                      "--param", "SR_STATS=10"]).start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        c = connect_lockstep(proc, signing_key=key)
        ack = c.set_mode("GUIDED")
        assert ack is not None and ack.result == 0
        assert c.set_param("GUID_TIMEOUT", 30.0) is not None   # signed PARAM_SET is accepted
        c.run_for(1.2)                                         # past the next 1 Hz HEARTBEAT
        assert c.last["HEARTBEAT"].custom_mode == MODE_GUIDED

        unsigned = _attack_frames(proc.sysid, None)
        wrong = _attack_frames(proc.sysid, generate_key())
        attacks = unsigned + wrong
        for b0 in range(0, len(attacks), BATCH):
            for f in attacks[b0:b0 + BATCH]:
                sock.sendto(f, ("127.0.0.1", proc.port))
            c.step(2)
        c.run_for(1.2)
        hb = c.last["HEARTBEAT"]
        assert SUPPORTED_MODES[hb.custom_mode] == "GUIDED", "an unsigned/wrong-key command changed the mode"
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, "an unsigned/wrong-key command disarmed"

        live = {}
        for m in c.step(24):   # the live counters (NAMED_VALUE_INT), before the valid phase
            if m.get_type() == "NAMED_VALUE_INT":
                live[m.name] = m.value
        assert live["unsig_rej"] == len(unsigned) and live["sig_bad"] == len(wrong)
        sent_before = c.mav.total_packets_sent

        # valid signed traffic afterwards: every one accepted
        q = roll_pitch_yaw_to_quaternion(math.radians(5), 0.0, 0.0)
        acks = 0
        for b0 in range(0, N_EACH, BATCH // 2):
            for k in range(b0, b0 + BATCH // 2):
                c.mav.set_attitude_target_send(k, proc.sysid, 1, 7, q, 0, 0, 0, 0.6)
                c.mav.command_long_send(proc.sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED, 0, 0, 0, 0, 0)
            msgs = c.step(2)
            acks += sum(1 for m in msgs if m.get_type() == "COMMAND_ACK"
                        and m.command == mavlink.MAV_CMD_DO_SET_MODE and m.result == 0)
        msgs = c.step(12)
        acks += sum(1 for m in msgs if m.get_type() == "COMMAND_ACK"
                    and m.command == mavlink.MAV_CMD_DO_SET_MODE and m.result == 0)
        sent_valid = c.mav.total_packets_sent - sent_before
        tel_good, tel_bad = c.mav.signing.goodsig_count, c.mav.signing.reject_count
    finally:
        sock.close()
        proc.stop()
    st = proc.stats()
    cnt = st["counters"]
    n_unsigned, n_wrong = len(unsigned), len(wrong)
    assert st["signing"] is True
    # 100 % of the unsigned and wrong-key frames rejected, each counted once
    assert cnt["unsig_rej"] == n_unsigned
    assert cnt["sig_bad"] == n_wrong
    # 0 valid ones rejected: every signed frame the client sent was accepted
    assert cnt["sig_replay"] == 0
    assert sent_valid == 2 * N_EACH
    assert cnt["sig_ok"] - live["sig_ok"] == sent_valid
    assert cnt["setpoints"] == N_EACH
    assert acks == N_EACH
    assert cnt["param_rej"] == 0 and cnt["bad_cmd"] == 0
    # the autopilot's own stream is signed with the key (the client accepts only signed telemetry)
    assert tel_good > 0 and tel_bad == 0
    proc.cleanup()


def test_companion_link_signs_and_wrong_key_link_is_ignored(tmp_path):
    """``companion.link.AutopilotLink(signing_key=...)``: handshake (GUIDED) and setpoints accepted;
    a link with another key gets no answer (its commands are rejected, our telemetry is not accepted)."""
    from companion.link import AutopilotLink

    key = generate_key()
    key_file = write_key(tmp_path / "uav0.key", key)
    proc = SitlProcess(model="kinematic", extra_args=["--armed", "--signing-key", str(key_file)]).start()
    link = bad = None
    try:
        link = AutopilotLink(f"udpout:127.0.0.1:{proc.port}", target_system=proc.sysid,
                             lockstep=LockstepCoordinator([("127.0.0.1", proc.lockstep_port)], timeout_s=20.0), timeout_s=20.0, signing_key=key)
        link.handshake()
        # the wrong-key link only after the good handshake: the SITL is then certainly bound and
        # answering, so its silence to `bad` is the signature check, not a start-up race
        bad = AutopilotLink(f"udpout:127.0.0.1:{proc.port}", target_system=proc.sysid, timeout_s=1.5,
                            signing_key=generate_key())
        with pytest.raises(TimeoutError):
            bad.handshake()
        sp = _Setpoint()
        for k in range(50):
            link.send_setpoint(sp, 0.01 * k)
        for _ in range(10):
            link.grant(12)
        assert link.last["HEARTBEAT"].custom_mode == MODE_GUIDED
        assert link.signing_stats()["goodsig"] > 0
    finally:
        for lk in (link, bad):
            if lk is not None:
                lk.close()
        proc.stop()
    cnt = proc.stats()["counters"]
    assert cnt["setpoints"] == 50
    assert cnt["sig_bad"] >= 1 and cnt["sig_replay"] == 0
    proc.cleanup()


class _Setpoint:
    """A level-flight attitude setpoint (what AutopilotLink.send_setpoint reads)."""

    type_mask = 7
    quaternion_wxyz = (1.0, 0.0, 0.0, 0.0)
    thrust = 0.6


def test_mission_with_signing_flies_the_same_as_without(tmp_path):
    """``skyweave mission run`` (signing and lockstep authentication are the default; ``--signing``
    kept for old command lines): per-UAV keys, every MAVLink frame in the companions' tlogs signed,
    and (lockstep, same seed) the same trajectories as the ``--no-signing`` run, so no setpoint
    of the companion and no authenticated GRANT was rejected."""
    import numpy as np

    from companion.signing import load_key
    from sitl.mission.launcher import run

    common = ["fixedwing", "--quiet", "--no-plots", "--seed", "3", "--duration", "4"]
    a = run(common + ["--out", str(tmp_path / "signed"), "--signing"])
    b = run(common + ["--out", str(tmp_path / "plain"), "--no-signing"])
    assert a["status"] == b["status"] == "ok"
    assert (tmp_path / "signed" / "keys" / "lockstep.key").is_file()
    assert not (tmp_path / "plain" / "keys").exists()
    keys = sorted((tmp_path / "signed" / "keys").glob("uav*.key"))
    assert len(keys) >= 2 and len({load_key(k) for k in keys}) == len(keys)
    tlogs = sorted((tmp_path / "signed").glob("uav*.tlog"))
    assert tlogs
    for tlog in tlogs:
        data, i, n_signed, n_all = tlog.read_bytes(), 0, 0, 0
        while i + 8 < len(data):
            i += 8                                        # tlog timestamp
            assert data[i] == mavlink.PROTOCOL_MARKER_V2
            signed = bool(data[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED)
            n_signed += signed
            n_all += 1
            i += data[i + 1] + mavlink.HEADER_LEN_V2 + 2 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
        assert n_all > 0 and n_signed == n_all
        ua = np.load(tmp_path / "signed" / tlog.with_suffix(".npz").name)
        ub = np.load(tmp_path / "plain" / tlog.with_suffix(".npz").name)
        np.testing.assert_array_equal(ua["pos_enu_m"], ub["pos_enu_m"])


def test_companion_with_key_rejects_an_unsigned_autopilot():
    """A companion configured with a key does not fly an autopilot that sends unsigned telemetry
    (e.g. one not provisioned with the key): its handshake fails and says why."""
    from companion.link import AutopilotLink

    proc = SitlProcess(model="kinematic", extra_args=["--armed"]).start()
    link = None
    try:
        link = AutopilotLink(f"udpout:127.0.0.1:{proc.port}", target_system=proc.sysid, timeout_s=2.0,
                             signing_key=generate_key())
        with pytest.raises(TimeoutError, match="same signing key"):
            link.handshake()
        assert link.signing_stats()["rejected"] + link.rx_rejected["not_signed"] > 0
        assert link.signing_stats()["goodsig"] == 0
    finally:
        if link is not None:
            link.close()
        proc.stop()
    proc.cleanup()
