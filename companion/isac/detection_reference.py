"""Reference label-free detector: the session-5 successive-cancellation loop (issue 14).

Kept as the accuracy reference for the fast path of :func:`companion.isac.detection.detect`
(``method="reference"``): per pass, the periodogram of the whole channel residual is
recomputed, CA-CFAR runs on it, the candidates within ``same_pass_window_db`` of each
sensor's strongest are added and every detection of those sensors is jointly refined, at
most ``max_passes`` passes. Same steps, same helpers (:mod:`companion.isac.multi_fit`).
"""

from __future__ import annotations

import numpy as np

from companion.isac.cfar import CfarConfig, cfar_threshold, local_max
from companion.isac.detection_records import DetectionBatch
from companion.isac.estimators import _coarse_map, _plan
from companion.isac.multi_fit import (_alias_plan, _alias_ratio, _finish, _joint_refine, _parabolic,
                                      _residual, _validated)


def detect_reference(z, config, cfar: CfarConfig, convention, range_model) -> DetectionBatch:
    """The multi-pass loop of the first label-free detector (checked inputs: ``z``
    ``[P, M_J, N_J] complex128``; see :func:`companion.isac.detection.detect`)."""
    plan = _plan(config, convention, cfar.range_oversample, cfar.rate_oversample)
    n_sensors = z.shape[0]
    resid = z
    vmax = config.max_range_rate_mps
    in_region = np.abs(plan.rates_mps) < vmax + plan.rate_step_mps      # [D]
    sen = np.zeros(0, dtype=np.int64)
    r = np.zeros(0)
    v = np.zeros(0)
    g = np.zeros(0, dtype=np.complex128)
    alt = np.zeros(0)                  # in-region rate of a detection moved to its alias
    ap = _alias_plan(config, plan, convention)
    window = 10.0 ** (-cfar.same_pass_window_db / 10.0)
    passes = 0
    live = np.arange(n_sensors)         # sensors whose residual changed in the last pass
    for _ in range(cfar.max_passes):
        grid = _coarse_map(resid[live], plan)                            # [L, D, K] complex64
        power = grid.real**2 + grid.imag**2
        hit = (power > cfar_threshold(power, cfar)) & local_max(power) & in_region[None, :, None]
        count = np.bincount(sen, minlength=n_sensors)
        hit &= (count[live] < cfar.max_detections)[:, None, None]
        li, di, ki = np.nonzero(hit)
        if li.size == 0:
            break
        passes += 1
        pw = power[li, di, ki]
        dk, dd = _parabolic(np.sqrt(power), li, di, ki)
        pi = live[li]
        live = np.unique(pi)
        strongest = np.zeros(n_sensors)
        np.maximum.at(strongest, pi, pw)
        keep = pw >= window * strongest[pi]
        pi, di, ki, pw, dk, dd = (x[keep] for x in (pi, di, ki, pw, dk, dd))
        # strongest first within each sensor, capped at the remaining room
        order = np.lexsort((-pw, pi))
        pi, di, ki, dk, dd = (x[order] for x in (pi, di, ki, dk, dd))
        rank = np.arange(pi.size) - np.searchsorted(pi, pi)
        ok = rank < cfar.max_detections - count[pi]
        pi, di, ki, dk, dd = (x[ok] for x in (pi, di, ki, dk, dd))
        alt = np.concatenate([alt, np.full(pi.size, np.nan)])
        sen = np.concatenate([sen, pi])
        r = np.concatenate([r, (ki + dk) * plan.range_step_m])
        v = np.concatenate([v, plan.rates_mps[di] + dd * plan.rate_step_mps])
        g = np.concatenate([g, np.zeros(pi.size, dtype=np.complex128)])
        # joint refinement of the sensors that got new detections (the others are unchanged)
        act = np.isin(sen, pi)
        r[act], v[act], g[act] = _joint_refine(z, plan, sen[act], r[act], v[act], g[act],
                                               cfar.max_sweeps, cfar.sweep_tolerance)
        resid = _residual(z, plan, sen, r, v, g)
        # a Doppler-aliased echo is fitted at its true rate now, before its in-region
        # lobes can be taken for targets of their own in later passes
        cand = np.nonzero(act & np.isnan(alt) & (sen.size > 0))[0]
        ratio, best, spread = _alias_ratio(resid, plan, ap, sen[cand], r[cand], v[cand], g[cand])
        switch = ratio > 1.0 + spread
        better = np.zeros(sen.size, dtype=bool)
        better[cand[switch]] = True
        if np.any(better):
            best = ap.rates_mps[best[switch]]
            alt[better] = v[better]
            v[better] = best
            r[act], v[act], g[act] = _joint_refine(z, plan, sen[act], r[act], v[act], g[act],
                                                   cfar.max_sweeps, cfar.sweep_tolerance)
            resid = _residual(z, plan, sen, r, v, g)
        keep = _validated(resid, plan, sen, r, v, g, cfar.pfa)
        if not np.all(keep):
            sen, r, v, g, alt = sen[keep], r[keep], v[keep], g[keep], alt[keep]
            act = np.isin(sen, pi)
            r[act], v[act], g[act] = _joint_refine(z, plan, sen[act], r[act], v[act], g[act],
                                                   cfar.max_sweeps, cfar.sweep_tolerance)
            resid = _residual(z, plan, sen, r, v, g)
    return _finish(resid, config, plan, ap, cfar, range_model, n_sensors, passes, sen, r, v, g, alt)
