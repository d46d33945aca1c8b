"""Stage 1 (sense): one UAV's echo channels -> range / range-rate reports (eq. 27-39).

The companion process calls it on the echo its radio delivered; the in-process runner calls it
on the very same echoes (``sitl.scene.formation_echoes``). Pure.
"""

from __future__ import annotations

from dataclasses import replace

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
    estimated per-RE SNR is below ``sensing.min_snr_db`` is dropped. With a stated radio bias
    (``sensing.range_bias_sigma_m`` / ``rate_bias_sigma_mps``) each report's variances gain its
    square (the bias is fixed per radio, unknown, zero-mean over radios). Returns ``(labels, reports)``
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
        rep = to_report(e, state)
        if sensing.range_bias_sigma_m > 0 or sensing.rate_bias_sigma_mps > 0:
            # the radio's stated calibration: its fixed bias is unknown, its variance is not
            rep = replace(rep, range_var_m2=rep.range_var_m2 + sensing.range_bias_sigma_m ** 2,
                          range_rate_var_m2ps2=rep.range_rate_var_m2ps2 + sensing.rate_bias_sigma_mps ** 2)
        keep_r.append(rep)
    return tuple(keep_l), tuple(keep_r)
