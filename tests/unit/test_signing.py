"""MAVLink 2 signing: key files (companion.signing) and the autopilot surface's signing policy."""

from __future__ import annotations

import math
import stat

import pytest

from companion import signing
from companion.signing import KEY_LEN_BYTES, SignatureGate, key_path, load_key, write_key, write_keys
from sitl.mavlink_surface import (
    MODE_FBWA, MODE_GUIDED, SIGNING_COUNTER_NAMES, UNSIGNED_ALLOWED, AutopilotSurface, SurfaceConfig, mavlink,
    roll_pitch_yaw_to_quaternion,
)

TS0 = signing.signing_timestamp(1_800_000_000.0)


# ----------------------------------------------------------------- key files
def test_write_and_load_roundtrip_with_0600(tmp_path):
    paths = write_keys(tmp_path / "keys", 3)
    assert [p.name for p in paths] == ["uav0.key", "uav1.key", "uav2.key"]
    keys = [load_key(p) for p in paths]
    assert all(len(k) == KEY_LEN_BYTES for k in keys)
    assert len(set(keys)) == 3                       # independent random keys
    for p in paths:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
        assert len(p.read_text().strip()) == 2 * KEY_LEN_BYTES


def test_write_refuses_overwrite_and_wrong_length(tmp_path):
    p = write_key(tmp_path / "k.key", bytes(range(32)))
    with pytest.raises(ValueError, match="already exists"):
        write_key(p, bytes(32))
    write_key(p, bytes(32), overwrite=True)
    assert load_key(p) == bytes(32)
    with pytest.raises(ValueError, match="32 bytes"):
        write_key(tmp_path / "short.key", bytes(16))
    with pytest.raises(ValueError, match="n_uavs"):
        write_keys(tmp_path, 0)
    with pytest.raises(ValueError, match="uav_index"):
        key_path(tmp_path, -1)


@pytest.mark.parametrize("text, match", [
    ("", "empty"),
    ("ab" * 16, "16 bytes"),                   # short
    ("ab" * 33, "33 bytes"),                   # long
    ("zz" * 32, "malformed"),                  # not hex
    ("ab" * 31 + "a", "malformed"),            # odd digit count
])
def test_load_rejects_bad_files(tmp_path, text, match):
    p = tmp_path / "bad.key"
    p.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        load_key(p)
    assert str(p) in str(e.value)


def test_load_missing_file_names_it(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_key(tmp_path / "nope.key")


def test_keygen_cli(tmp_path, capsys):
    from sitl.cli import main

    assert main(["keygen", "--uavs", "2", "--out", str(tmp_path)]) == 0
    assert len(load_key(tmp_path / "uav1.key")) == KEY_LEN_BYTES
    assert "uav0.key" in capsys.readouterr().out


def test_signing_timestamp_units():
    assert signing.signing_timestamp(signing.SIGNING_EPOCH_UNIX_S) == 0
    assert signing.signing_timestamp(signing.SIGNING_EPOCH_UNIX_S + 1.0) == 100_000   # 10 us ticks
    assert signing.signing_timestamp(0.0) == 0


# ----------------------------------------------------------------- gate vs pymavlink
def _signer(key: bytes, ts: int, sysid: int = 255, compid: int = 191, link_id: int = 1):
    g = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    g.signing.secret_key = key
    g.signing.sign_outgoing = True
    g.signing.timestamp = ts
    g.signing.link_id = link_id
    return g


def test_gate_accepts_pymavlink_signatures_and_rejects_wrong_key_and_replay(rng):
    key = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    other = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    gate = SignatureGate(key, TS0)
    good = _signer(key, TS0 + 10)
    frames = [bytes(good.heartbeat_encode(6, 8, 0, 0, 0).pack(good)) for _ in range(5)]
    assert [gate.check(f, 255, 191) for f in frames] == ["ok"] * 5
    assert gate.check(frames[2], 255, 191) == "replay"            # same timestamp again
    bad = _signer(other, TS0 + 10_000)
    assert gate.check(bytes(bad.heartbeat_encode(6, 8, 0, 0, 0).pack(bad)), 255, 191) == "bad"
    # a forged frame with a far-future timestamp must not lock the valid stream out
    forged = bytearray(frames[0])
    forged[-12:-6] = (TS0 + 10**9).to_bytes(6, "little")
    assert gate.check(bytes(forged), 255, 191) == "bad"
    nxt = bytes(good.heartbeat_encode(6, 8, 0, 0, 0).pack(good))
    assert gate.check(nxt, 255, 191) == "ok"
    # a brand-new stream more than a minute behind our clock is refused
    stale = _signer(key, gate.timestamp - signing.NEW_STREAM_WINDOW_TICKS - 1, link_id=7)
    assert gate.check(bytes(stale.heartbeat_encode(6, 8, 0, 0, 0).pack(stale)), 255, 191) == "replay"


def test_gate_rejects_wrong_key_length():
    with pytest.raises(ValueError, match="32 bytes"):
        SignatureGate(bytes(31))


# ----------------------------------------------------------------- surface policy
def _surface(key: bytes | None):
    return AutopilotSurface(SurfaceConfig(sysid=1, armed=True, initial_mode=MODE_FBWA, signing_key=key,
                                          signing_timestamp=TS0))


def _msgs(g):
    q = roll_pitch_yaw_to_quaternion(math.radians(10), 0.0, 0.0)
    return {
        "mode": lambda: g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED, 0, 0, 0, 0, 0),
        "setpoint": lambda: g.set_attitude_target_encode(0, 1, 1, 7, q, 0, 0, 0, 0.6),
        "disarm": lambda: g.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0),
        "set_mode": lambda: g.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED),
        "param": lambda: g.param_set_encode(1, 1, b"GUID_TIMEOUT", 9.0, mavlink.MAV_PARAM_TYPE_REAL32),
        "heartbeat": lambda: g.heartbeat_encode(6, 8, 0, 0, 0),
        "param_list": lambda: g.param_request_list_encode(1, 1),
    }


def test_surface_without_key_unchanged():
    s = _surface(None)
    g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    m = _msgs(g)
    s.handle_datagram(bytes(m["mode"]().pack(g)), 1000)
    assert s.mode == MODE_GUIDED
    assert not any(k in s.stats() for k in SIGNING_COUNTER_NAMES)
    assert s.mav.signing.sign_outgoing is False


@pytest.mark.parametrize("signer", ["unsigned", "wrong_key", "mavlink1"])
def test_surface_rejects_state_changes_not_signed_with_its_key(rng, signer):
    key = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    s = _surface(key)
    if signer == "wrong_key":
        g = _signer(bytes(rng.integers(0, 256, 32, dtype=int).tolist()), TS0 + 5)
    else:
        g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    m = _msgs(g)
    params_before = s.params.get("GUID_TIMEOUT")
    n = 0
    for name in ("mode", "setpoint", "disarm", "set_mode", "param"):
        for _ in range(20):
            s.handle_datagram(bytes(m[name]().pack(g, force_mavlink1=signer == "mavlink1")), 1000 + n)
            n += 1
    assert s.mode == MODE_FBWA and s.armed and s.setpoint is None
    assert s.params.get("GUID_TIMEOUT") == params_before
    st = s.stats()
    assert st["setpoints"] == 0 and st["rx_msgs"] == 0
    rejected = st["sig_bad"] if signer == "wrong_key" else st["unsig_rej"]
    assert rejected == n
    assert st["sig_ok"] == 0


def test_surface_accepts_signed_and_policy_unsigned(rng):
    key = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    s = _surface(key)
    g = _signer(key, TS0 + 5)
    m = _msgs(g)
    s.handle_datagram(bytes(m["mode"]().pack(g)), 1000)
    assert s.mode == MODE_GUIDED
    for k in range(50):
        s.handle_datagram(bytes(m["setpoint"]().pack(g)), 2000 + k)
    st = s.stats()
    assert st["setpoints"] == 50 and st["sig_ok"] == 51 and st["sig_bad"] == st["unsig_rej"] == 0
    # read-only messages pass unsigned (a ground station without the key)
    u = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    um = _msgs(u)
    assert {"HEARTBEAT", "PARAM_REQUEST_LIST"} <= UNSIGNED_ALLOWED
    s.handle_datagram(bytes(um["heartbeat"]().pack(u)), 3000)
    replies = s.handle_datagram(bytes(um["param_list"]().pack(u)), 3001)
    assert any(r.get_type() == "PARAM_VALUE" for r in replies)
    assert s.stats()["unsig_ok"] == 2
    # our own replies are signed with the key
    buf = bytes(replies[0].pack(s.mav))
    assert buf[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert SignatureGate(key, 0).check(buf, 1, 1) == "ok"


def test_surface_rejects_a_replayed_signed_setpoint(rng):
    key = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    s = _surface(key)
    g = _signer(key, TS0 + 5)
    m = _msgs(g)
    s.handle_datagram(bytes(m["mode"]().pack(g)), 1000)
    frame = bytes(m["setpoint"]().pack(g))
    s.handle_datagram(frame, 2000)
    for k in range(10):                       # an eavesdropper replays the captured frame
        s.handle_datagram(frame, 3000 + k)
    st = s.stats()
    assert st["setpoints"] == 1 and st["sig_replay"] == 10 and st["sig_ok"] == 2


def test_written_keys_are_the_mavproxy_derivation_of_their_passphrase_files(tmp_path):
    """A MAVProxy user types ``signing key $(cat RUN/keys/uav0.passphrase)``: MAVProxy's key is
    SHA-256 of the passphrase (mavproxy_signing.passphrase_to_key), which must be uav0.key."""
    import hashlib
    import stat

    from companion.signing import load_key, passphrase_path, write_keys

    paths = write_keys(tmp_path, 3)
    phrases = [passphrase_path(tmp_path, i).read_text().strip() for i in range(3)]
    assert len(set(phrases)) == 3 and all(len(p) >= 43 and p.isascii() and " " not in p for p in phrases)
    for p, ph in zip(paths, phrases):
        assert load_key(p) == hashlib.sha256(ph.encode("ascii")).digest()
        assert stat.S_IMODE(passphrase_path(tmp_path, paths.index(p)).stat().st_mode) == 0o600


# ----------------------------------------------------------------- FrameSigner
def _pymavlink_signer(key: bytes, ts: int, link_id: int) -> "mavlink.MAVLink":
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp, mav.signing.link_id = ts, link_id
    return mav


@pytest.mark.parametrize("ts", [TS0, (1 << 48) - 2, (1 << 48) + 5])   # incl. past the 6 timestamp bytes
def test_frame_signer_is_byte_identical_to_pymavlink(rng, ts):
    key = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    ref, ours = _pymavlink_signer(key, ts, 3), _pymavlink_signer(key, ts, 3)
    signer = signing.FrameSigner(key)
    for i in range(40):     # several message types, seq and timestamps advancing on both sides
        make = [lambda m: m.attitude_encode(i, 0.1 * i, -0.2, 0.3, 0.0, 0.5, -0.6),
                lambda m: m.global_position_int_encode(i, 473_977_000 + i, 85_455_000, 100_000, 100_000, 1, -2, 3, 9000),
                lambda m: m.heartbeat_encode(1, 3, 0, 0, 4)][i % 3]
        a, b = make(ref).pack(ref), signer.pack(make(ours), ours)
        assert a == b
        ref.seq = ours.seq = (ref.seq + 1) % 256
    assert ours.signing.timestamp == ref.signing.timestamp == ts + 40
    assert SignatureGate(key, 0).check(b, 7, 1) == "ok"      # and the gate accepts what it signs


def test_frame_signer_unsigned_link_packs_unsigned(rng):
    key = bytes(rng.integers(0, 256, 32, dtype=int).tolist())
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    buf = signing.FrameSigner(key).pack(mav.heartbeat_encode(1, 3, 0, 0, 4), mav)
    assert buf == mav.heartbeat_encode(1, 3, 0, 0, 4).pack(mav) and not buf[2] & mavlink.MAVLINK_IFLAG_SIGNED
    with pytest.raises(ValueError):
        signing.FrameSigner(bytes(31))
