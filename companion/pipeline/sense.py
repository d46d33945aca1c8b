"""Stage 1 (sense): one UAV's echo channels -> range / range-rate reports (eq. 27-39).

The companion process calls it on the echo its radio delivered; the in-process runner calls it
on the very same echoes (``sitl.scene.formation_echoes``). Pure.
"""

from __future__ import annotations

import numpy as np

from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import estimate_arrays, to_report
from companion.records import RangeDopplerReport, UavState
from companion.scenario import SensingSpec


def sense(channels: np.ndarray, labels, config: DmrsConfig, sensing: SensingSpec,
          state: UavState) -> tuple[tuple[int, ...], tuple[RangeDopplerReport, ...]]:
    """Reports of one UAV's sensing instant.

    ``channels``: ``[K, M_J, N_J]`` complex (any precision; estimated in complex128); ``labels``:
    ``[K]`` the association key that travels with each echo (the world's obstacle index: an
    oracle association, used only by :func:`companion.pipeline.track.group_reports`); ``state``:
    the UAV's own navigation state at the sensing instant (ENU m, m/s). A detection whose
    estimated per-RE SNR is below ``sensing.min_snr_db`` is dropped. Returns ``(labels, reports)``
    of the kept detections, in echo order."""
    ch = np.asarray(channels)
    if ch.ndim != 3 or ch.shape[0] == 0:
        return (), ()
    if len(labels) != ch.shape[0]:
        raise ValueError(f"sense: {len(labels)} labels for {ch.shape[0]} channels")
    est = estimate_arrays(ch.astype(np.complex128, copy=False), config, sensing.estimator,
                          convention=sensing.convention)
    keep_l, keep_r = [], []
    for j in range(len(est)):
        e = est[j]
        if e.snr_db < sensing.min_snr_db:
            continue
        keep_l.append(int(labels[j]))
        keep_r.append(to_report(e, state))
    return tuple(keep_l), tuple(keep_r)
