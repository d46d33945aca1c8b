"""MAVLink 2 signing keys and signature checks (pure: hashlib only, no pymavlink).

Key files (docs/security.md, "MAVLink 2 signing"): one 32-byte secret per UAV, stored as one line
of 64 hex digits in ``<dir>/uav<I>.key`` with permissions 0600. The same key is given to
the UAV's autopilot (``skyweave sitl --signing-key FILE``; on ArduPilot/PX4 via
SETUP_SIGNING) and to its companion (``AutopilotLink(..., signing_key=key)``).

Signature (MAVLink 2 spec, "Message signing"): a signed frame ends in a 13-byte block
``link_id (1) | timestamp (6, little endian, 10 us units since 2015-01-01T00:00:00Z)
| signature (6)`` where ``signature = SHA-256(key + frame[:-6])[:6]``.
:class:`SignatureGate` checks the signature FIRST and only then the per-stream
timestamp (stream = (link_id, src system, src component), timestamps must increase), so
a forged frame with a huge timestamp cannot lock a valid stream out (pymavlink 2.4.50's
``check_signature`` updates the stream timestamp before comparing the signature).
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import secrets
from functools import partial
from pathlib import Path

#: Secret key length, bytes (MAVLink 2 SETUP_SIGNING.secret_key).
KEY_LEN_BYTES: int = 32
#: Signature block: link id (1) + timestamp (6) + signature (6), bytes.
SIGNATURE_BLOCK_LEN_BYTES: int = 13
SIGNATURE_LEN_BYTES: int = 6
#: MAVLink 2 incompat flag "signed".
IFLAG_SIGNED: int = 0x01
#: Signing epoch 2015-01-01T00:00:00Z as a unix time, s.
SIGNING_EPOCH_UNIX_S: int = 1_420_070_400
#: Shortest frame :meth:`SignatureGate.check` looks at: a 12-byte MAVLink 2 header + CRC and the block.
_MIN_SIGNED_FRAME_BYTES: int = SIGNATURE_BLOCK_LEN_BYTES + 12
#: The 6 timestamp bytes of a signature block (pymavlink packs ``<Q`` and keeps 6).
_TIMESTAMP_MASK: int = (1 << 48) - 1
#: Timestamp ticks per second (unit 10 microseconds).
SIGNING_TICKS_PER_S: int = 100_000
#: A new stream may start at most this far behind our timestamp (spec: one minute), ticks.
NEW_STREAM_WINDOW_TICKS: int = 60 * SIGNING_TICKS_PER_S
#: Key file permissions (owner read/write only).
KEY_FILE_MODE: int = 0o600


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink signing timestamp (10 us ticks since 2015-01-01) of a unix time in seconds."""
    return max(0, int((float(unix_time_s) - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S))


def generate_key() -> bytes:
    """A fresh random 32-byte key from the OS's CSPRNG (never seeded: keys must not repeat)."""
    return secrets.token_bytes(KEY_LEN_BYTES)


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte key of a signing passphrase: SHA-256 of its ASCII bytes, the derivation of
    MAVProxy's ``signing key PASSPHRASE`` / ``signing setup PASSPHRASE`` (and Mission Planner's), so
    a ground station given ``uav<I>.passphrase`` signs with the key in ``uav<I>.key``."""
    return hashlib.sha256(str(passphrase).encode("ascii")).digest()


def generate_passphrase() -> str:
    """A fresh passphrase: 43 URL-safe ASCII characters of the OS's CSPRNG (256 bits), no spaces, so
    it is one argument of a ground station's command line."""
    return secrets.token_urlsafe(KEY_LEN_BYTES)


def passphrase_path(directory: Path | str, uav_index: int) -> Path:
    """Passphrase file of UAV ``uav_index`` (0-based) next to its key file."""
    return key_path(directory, uav_index).with_suffix(".passphrase")


def key_path(directory: Path | str, uav_index: int) -> Path:
    """Key file of UAV ``uav_index`` (0-based, = SITL instance) in ``directory``."""
    if int(uav_index) < 0:
        raise ValueError(f"uav_index must be >= 0, got {uav_index}")
    return Path(directory) / f"uav{int(uav_index)}.key"


def parse_key(text: str, source: str = "key") -> bytes:
    """Decode a key file's text (64 hex digits, surrounding whitespace allowed)."""
    s = text.strip()
    if not s:
        raise ValueError(f"{source}: empty key file (expected {2 * KEY_LEN_BYTES} hex digits)")
    try:
        key = bytes.fromhex(s)
    except ValueError:
        raise ValueError(f"{source}: malformed key, expected {2 * KEY_LEN_BYTES} hex digits") from None
    if len(key) != KEY_LEN_BYTES:
        raise ValueError(f"{source}: key is {len(key)} bytes, expected {KEY_LEN_BYTES} "
                         f"({2 * KEY_LEN_BYTES} hex digits)")
    return key


def load_key(path: Path | str) -> bytes:
    """Read a 32-byte key file; ValueError naming the file for a missing/short/malformed one."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"signing key file {p} does not exist")
    return parse_key(p.read_text(encoding="ascii", errors="replace"), source=f"signing key file {p}")


def write_key(path: Path | str, key: bytes, *, overwrite: bool = False) -> Path:
    """Write ``key`` (32 bytes) as hex to ``path`` with mode 0600 (created so, never world-readable)."""
    key = bytes(key)
    if len(key) != KEY_LEN_BYTES:
        raise ValueError(f"key must be {KEY_LEN_BYTES} bytes, got {len(key)}")
    p = Path(path)
    if p.exists() and not overwrite:
        raise ValueError(f"signing key file {p} already exists (use overwrite)")
    p.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(p, flags, KEY_FILE_MODE)
    try:
        os.fchmod(fd, KEY_FILE_MODE)
        os.write(fd, (key.hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return p


def write_keys(directory: Path | str, n_uavs: int, *, overwrite: bool = False) -> list[Path]:
    """One fresh key file per UAV 0..n_uavs-1 in ``directory``; returns their paths. Each key is
    :func:`passphrase_key` of a fresh :func:`generate_passphrase`, written next to it as
    ``uav<I>.passphrase`` (0600, one line) for a ground station that takes a passphrase (MAVProxy
    ``signing key``; docs/security.md)."""
    if int(n_uavs) < 1:
        raise ValueError(f"n_uavs must be >= 1, got {n_uavs}")
    out = []
    for i in range(int(n_uavs)):
        phrase = generate_passphrase()
        out.append(write_key(key_path(directory, i), passphrase_key(phrase), overwrite=overwrite))
        _write_secret(passphrase_path(directory, i), phrase + "\n", overwrite=overwrite)
    return out


def _write_secret(path: Path, text: str, *, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise ValueError(f"signing passphrase file {path} already exists (use overwrite)")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, KEY_FILE_MODE)
    try:
        os.fchmod(fd, KEY_FILE_MODE)
        os.write(fd, text.encode("ascii"))
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- checks
def frame_signature(key: bytes, frame_without_sig: bytes) -> bytes:
    """The 6-byte signature of a signed frame: SHA-256(key + header..timestamp)[:6]."""
    return hashlib.sha256(bytes(key) + bytes(frame_without_sig)).digest()[:SIGNATURE_LEN_BYTES]


class SignatureGate:
    """Verify signed MAVLink 2 frames against one key, with per-stream replay protection.

    ``timestamp`` is our signing clock (10 us ticks); it follows the largest accepted
    timestamp, as the spec asks. :meth:`check` returns ``"ok"``, ``"bad"`` (signature
    mismatch or malformed block) or ``"replay"`` (timestamp not newer than the stream's
    last one, or a new stream more than a minute behind our clock). Only ``"ok"`` frames
    change state.
    """

    def __init__(self, key: bytes, timestamp: int = 0) -> None:
        key = bytes(key)
        if len(key) != KEY_LEN_BYTES:
            raise ValueError(f"signing key must be {KEY_LEN_BYTES} bytes, got {len(key)}")
        self.key = key
        #: SHA-256 state after the key: each check copies it and hashes only the frame (the same
        #: digest as :func:`frame_signature`, without re-hashing the key; about 2x faster per frame)
        self._keyed = hashlib.sha256(key)
        self.timestamp = int(timestamp)
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        #: after a restart (companion.signing_state): a new stream must be newer than this, ticks
        self.restart_floor: int = 0

    def reset(self) -> None:
        self.stream_timestamps.clear()

    def check(self, frame: bytes, src_system: int, src_component: int) -> str:
        """Verdict on one signed frame (``bytes`` or ``bytearray``, signature block included).

        Runs once per received telemetry frame (about 40 per second per UAV), so it is written
        flat: one keyed-hash copy, no intermediate copies of the frame, the stream tuple built
        only after the signature matched (issue 13: the per-frame cost of signing)."""
        if len(frame) < _MIN_SIGNED_FRAME_BYTES:
            return "bad"
        h = self._keyed.copy()
        h.update(frame[:-SIGNATURE_LEN_BYTES])
        if not hmac.compare_digest(h.digest()[:SIGNATURE_LEN_BYTES], frame[-SIGNATURE_LEN_BYTES:]):
            return "bad"
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-SIGNATURE_BLOCK_LEN_BYTES], src_system, src_component)
        last = self.stream_timestamps.get(stream)
        if last is not None:
            if ts <= last:
                return "replay"
        elif ts + NEW_STREAM_WINDOW_TICKS < self.timestamp or ts <= self.restart_floor:
            return "replay"
        self.stream_timestamps[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        return "ok"


class FrameSigner:
    """Signs outgoing MAVLink 2 frames exactly as pymavlink's ``MAVLink_message.sign_packet`` does
    (same bytes, same ``mav.signing.timestamp`` / ``link_id`` bookkeeping), from a keyed SHA-256
    copy instead of a fresh ``hashlib.new`` + key per frame.

    :meth:`pack` puts the signer on the one message instance it packs (pymavlink's ``_pack``
    calls ``self.sign_packet(mav)`` when ``mav.signing.sign_outgoing``): no library class is
    patched. Used by the SITL autopilot, which signs about 40 telemetry frames per second per
    UAV (issue 13's per-frame cost). Tested byte for byte against pymavlink's own signing.
    """

    def __init__(self, key: bytes) -> None:
        key = bytes(key)
        if len(key) != KEY_LEN_BYTES:
            raise ValueError(f"signing key must be {KEY_LEN_BYTES} bytes, got {len(key)}")
        self._keyed = hashlib.sha256(key)

    def pack(self, msg, mav) -> bytes:
        """``msg.pack(mav)``, signed by this signer when ``mav.signing.sign_outgoing`` is set."""
        msg.sign_packet = partial(self._sign, msg)
        return msg.pack(mav)

    def _sign(self, msg, mav) -> None:
        sg = mav.signing
        buf = msg._msgbuf           # header + payload + CRC, a bytearray pymavlink owns
        buf += (int(sg.link_id) | ((int(sg.timestamp) & _TIMESTAMP_MASK) << 8)).to_bytes(7, "little")
        h = self._keyed.copy()
        h.update(buf)
        buf += h.digest()[:SIGNATURE_LEN_BYTES]
        sg.timestamp += 1


# --------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    """``skyweave keygen --uavs N --out DIR``: one 0600 key file per UAV."""
    ap = argparse.ArgumentParser(prog="skyweave keygen",
                                 description="Write one MAVLink 2 signing key per UAV (DIR/uav<I>.key, hex, 0600).")
    ap.add_argument("--uavs", type=int, required=True, help="number of UAVs (keys uav0..uav<N-1>)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--force", action="store_true", help="overwrite existing key files")
    args = ap.parse_args(argv)
    for p in write_keys(args.out, args.uavs, overwrite=args.force):
        print(p)
    return 0
