"""Byte encoding of a :class:`~companion.tracking.records.DetectionList` (companion -> MUAV), for the
mesh to carry as a message body (the mesh kind, keys and signing stay the mesh's: this is only the
payload, little-endian, fixed layout):

    head  "<HdH3d3d"  uav id, time s, K, sensor position ENU m (3), velocity ENU m/s (3)
    row   "<5dB"      range m, range rate m/s, range var m^2, rate var m^2/s^2, SNR dB, aliased (0/1)

``K <= MAX_DETECTIONS`` (the detector's largest list, ``CfarConfig.max_detections`` <= 256).
Decoding checks the exact length and revalidates every field (finite, variances > 0, range >= 0)
through the record's own checks; anything else raises ``ValueError``.
"""

from __future__ import annotations

import struct

import numpy as np

from companion.tracking.records import DetectionList

_HEAD = struct.Struct("<HdH3d3d")
_ROW = struct.Struct("<5dB")
MAX_DETECTIONS: int = 256


def encode_detections(d: DetectionList) -> bytes:
    """The payload of ``d``."""
    k = len(d)
    if k > MAX_DETECTIONS:
        raise ValueError(f"detections: {k} > {MAX_DETECTIONS}")
    parts = [_HEAD.pack(int(d.uav_id), float(d.time_s), k, *map(float, d.sensor_position_enu_m),
                        *map(float, d.sensor_velocity_enu_mps))]
    for i in range(k):
        parts.append(_ROW.pack(float(d.range_m[i]), float(d.range_rate_mps[i]), float(d.range_var_m2[i]),
                               float(d.range_rate_var_m2ps2[i]), float(d.snr_db[i]), int(bool(d.possibly_aliased[i]))))
    return b"".join(parts)


def decode_detections(payload: bytes) -> DetectionList:
    """Inverse of :func:`encode_detections`; ``ValueError`` on a bad length or field."""
    if len(payload) < _HEAD.size:
        raise ValueError(f"detections: payload of {len(payload)} bytes is shorter than the header")
    h = _HEAD.unpack_from(payload, 0)
    uav, t, k = h[0], h[1], h[2]
    if k > MAX_DETECTIONS:
        raise ValueError(f"detections: K = {k} > {MAX_DETECTIONS}")
    if len(payload) != _HEAD.size + k * _ROW.size:
        raise ValueError(f"detections: {len(payload)} bytes for K = {k}")
    rows = np.array([_ROW.unpack_from(payload, _HEAD.size + i * _ROW.size) for i in range(k)],
                    dtype=np.float64).reshape(k, 6)
    if np.any((rows[:, 5] != 0) & (rows[:, 5] != 1)):
        raise ValueError("detections: aliased flag must be 0 or 1")
    return DetectionList(uav, t, h[3:6], h[6:9], rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4],
                         rows[:, 5].astype(bool))
