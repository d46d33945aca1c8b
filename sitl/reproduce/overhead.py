"""ISAC communication overhead of the mesh against the paper's ``2 C_t (P - 1)`` (Section III).

The paper: in a system with separate radar and communication, every AUAV sends its measurement to
the MUAV and receives its VFT back, ``2 C_t`` per AUAV per cycle, ``C_t`` the overhead of one such
message; with ISAC both ride on the sensing waveform, so ``2 C_t (P - 1)`` per cycle is saved.

Ours: the payloads the mesh carries per 1 s cycle for that exchange are the AUAVs' ``report``
messages (:class:`companion.mesh.messages.ReportsMsg`, one per AUAV, one report per detected
obstacle) and the MUAV's VFT broadcasts (``vfts0`` now / ``vfts1`` ahead, one message holding all P
targets; ``vfts2`` the VFEO plan only in VFEO cycles). Their sizes are the codec's
(:func:`companion.mesh.codec.encode`, header included), which is exactly what
:class:`companion.mesh.traffic.TrafficCounter` counts in a mesh mission (``mesh.traffic`` of each
process record; :func:`traffic_per_cycle` reads it from a run folder's part summaries).

Fusion models: ``difference`` (eq. 40-41: the MUAV differences the AUAVs' absolute ranges / range
rates, ours) and ``absolute`` (fusing the absolute values, ``crlb_absolute``). Both need the same
report per AUAV (absolute range, range rate, their variances, the sensor's position and velocity),
so the message size is the same; the absolute model's message is computed from the message
definition (the absolute fusion model of helper h14a was not merged when this was written).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.mesh import codec
from companion.records import FormationTargets, RangeDopplerReport

#: Fusion models whose report message is sized here.
MODELS = ("difference", "absolute")


def _report(uid: int) -> RangeDopplerReport:
    return RangeDopplerReport(uav_id=uid, time_s=1.0, range_m=100.0, range_rate_mps=-3.0, range_var_m2=1e-4,
                              range_rate_var_m2ps2=1e-4, snr_db=20.0, sensor_position_enu_m=np.zeros(3),
                              sensor_velocity_enu_mps=np.zeros(3))


def report_bytes(n_obstacles: int = 1, model: str = "difference") -> int:
    """Encoded bytes of one AUAV's ``report`` message with ``n_obstacles`` reports under ``model``."""
    if model not in MODELS:
        raise ValueError(f"model: {model!r} is not one of {MODELS}")
    reps = tuple(_report(2) for _ in range(n_obstacles))
    return len(codec.encode(codec.ReportsMsg(2, 1, 1.0, tuple(range(n_obstacles)), reps)))


def vfts_bytes(p: int, slot: int = codec.SLOT_NOW) -> int:
    """Encoded bytes of one VFT broadcast holding ``p`` targets."""
    ft = FormationTargets(time_s=1.0, uav_ids=tuple(range(1, p + 1)), targets_enu_m=np.zeros((p, 3)),
                          angles_rad=np.linspace(0.0, 6.0, p), leader_position_enu_m=np.zeros(3),
                          leader_velocity_enu_mps=np.zeros(3), radius_m=20.0)
    return len(codec.encode(codec.VftsMsg(1, 1, ft, slot=slot)))


@dataclass(frozen=True)
class OverheadRow:
    """Per-cycle sensing-communication bytes of a P-UAV formation (one obstacle detected)."""

    p: int
    model: str
    reports_b: int          #: (P - 1) AUAV report messages
    vfts_b: int             #: the VFT broadcasts of one cycle (now + ahead)
    total_b: int            #: reports + VFTs: what ISAC carries on the sensing waveform
    c_t_b: float            #: C_t: mean of one AUAV's report and one point-to-point VFT message
    paper_b: float          #: 2 C_t (P - 1)

    @property
    def ratio(self) -> float:
        return self.total_b / self.paper_b


def overhead_rows(sizes=(5, 10, 20, 30, 40, 50), model: str = "difference", n_obstacles: int = 1,
                  vfts_per_cycle: int = 2) -> list[OverheadRow]:
    """Bytes per cycle of the mesh's report + VFT traffic for every ``P`` of ``sizes`` against
    ``2 C_t (P - 1)`` with ``C_t`` = the mean of one report message and one single-target VFT message."""
    rb = report_bytes(n_obstacles, model)
    c_t = 0.5 * (rb + vfts_bytes(1))
    out = []
    for p in sizes:
        reports = (p - 1) * rb
        vf = vfts_per_cycle * vfts_bytes(p)
        out.append(OverheadRow(int(p), model, reports, vf, reports + vf, c_t, 2.0 * c_t * (p - 1)))
    return out


def traffic_per_cycle(run_dir: Path) -> dict[str, float]:
    """kind -> payload bytes sent per cycle, summed over the processes of a mesh run folder (their
    ``mesh.traffic.sent`` counters in ``*.json`` part summaries), per cycle of the longest part."""
    tot: dict[str, int] = {}
    cycles = 0
    for f in Path(run_dir).rglob("*.json"):
        try:
            doc = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        m = doc.get("mesh") if isinstance(doc, dict) else None
        if not isinstance(m, dict) or "traffic" not in m:
            continue
        for k, v in m["traffic"].get("sent", {}).items():
            tot[k] = tot.get(k, 0) + int(v["bytes"])
        cycles = max(cycles, int(doc.get("cycles", doc.get("n_cycles", 0)) or 0))
    return {k: v / cycles for k, v in tot.items()} if cycles else {k: float(v) for k, v in tot.items()}
