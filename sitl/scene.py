"""The world's truth at one instant and the ISAC echoes it makes (eq. 17-18, 26/31).

Used by the world process and by the in-process runner (the same echoes for the same cycle:
noise from :func:`companion.seeds.stream` ``("echo", cycle)``, UAVs in id order). Ground truth
lives here, in the world; the pipeline sees only the echoes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import seeds
from companion.isac.dmrs import DmrsConfig
from companion.isac.snr import SNR_DB_LIMITS, snr_model
from sitl.echo import synthesize_channel

#: Fraction of the DM-RS unambiguous range / range-rate region in which the world makes an echo
#: (outside it the labelled-echo model has no alias physics; label-free sensing replaces this).
REGION_MARGIN: float = 0.98


@dataclass(frozen=True)
class ObstacleTruth:
    """Ground truth of one active obstacle at one instant (ENU m, m/s)."""

    index: int
    name: str
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    radius_m: float


def obstacle_truth(scn, time_s: float) -> tuple[ObstacleTruth, ...]:
    """Active obstacles of scenario ``scn`` at ``time_s`` (eq. 17: constant velocity)."""
    return tuple(ObstacleTruth(i, o.name, o.position_at(time_s), np.asarray(o.velocity_enu_mps, dtype=np.float64),
                               o.radius_m)
                 for i, o in enumerate(scn.obstacles) if o.active(time_s))


def echo_rng(seed: int, cycle: int) -> np.random.Generator:
    """The echo noise stream of one sensing cycle."""
    return seeds.stream(seed, "echo", cycle)


def radio_biases(scn) -> tuple[np.ndarray, np.ndarray]:
    """Each UAV's fixed radar range bias (m) and range-rate bias (m/s), ``[P]`` each in
    ``scn.uav_ids`` order, drawn once per mission from N(0, ``sensing.range_bias_sigma_m``^2) and
    N(0, ``sensing.rate_bias_sigma_mps``^2) (stream ``("radio-bias",)`` of the scenario seed). World
    truth: only the echo synthesis applies them; the companion knows only the sigmas. Zeros when
    both sigmas are 0 (no draw)."""
    se = scn.sensing
    p = len(scn.uav_ids)
    if se.range_bias_sigma_m == 0 and se.rate_bias_sigma_mps == 0:
        return np.zeros(p), np.zeros(p)
    z = seeds.stream(scn.seed, "radio-bias").standard_normal((2, p))
    return se.range_bias_sigma_m * z[0], se.rate_bias_sigma_mps * z[1]


def formation_echoes(scn, config: DmrsConfig, pos: np.ndarray, vel: np.ndarray,
                     truths, rng: np.random.Generator, range_bias_m=None,
                     rate_bias_mps=None) -> list[tuple[list[int], np.ndarray]]:
    """Per UAV row of ``pos`` / ``vel`` (``[P, 3]`` ENU m, m/s): ``(labels, channels [K, M_J, N_J]
    complex64)`` of the obstacles in ``truths`` inside the unambiguous region (eq. 26/31 with the
    scenario's SNR model). Noise is drawn obstacle by obstacle, UAV rows in order.
    ``range_bias_m`` / ``rate_bias_mps`` (``[P]`` per row, None: none; :func:`radio_biases`): each
    radio's fixed bias, added to the true range and rate its echo is synthesised at."""
    sm = snr_model(scn.sensing, config)
    out: list[tuple[list[int], list]] = [([], []) for _ in range(len(pos))]
    _, rhi = config.range_limits_m
    _, vhi = config.range_rate_limits_mps
    for tr in truths:
        d = tr.position_enu_m[None, :] - pos
        r = np.linalg.norm(d, axis=1)
        rate = np.einsum("pi,pi->p", d, tr.velocity_enu_mps[None, :] - vel) / np.maximum(r, 1e-9)
        ok = (r < REGION_MARGIN * rhi) & (r > 0) & (np.abs(rate) < REGION_MARGIN * vhi)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            continue
        snr = np.clip(sm.snr_db(np.maximum(r[idx], 1.0)), SNR_DB_LIMITS[0], SNR_DB_LIMITS[1])
        r_m, rate_mps = r[idx], rate[idx]
        if range_bias_m is not None and np.any(range_bias_m):    # zeros (no bias): the unbiased arrays as they are
            r_m = np.maximum(r_m + np.asarray(range_bias_m, dtype=np.float64)[idx], 0.0)
        if rate_bias_mps is not None and np.any(rate_bias_mps):
            rate_mps = rate_mps + np.asarray(rate_bias_mps, dtype=np.float64)[idx]
        z = synthesize_channel(r_m, rate_mps, config, snr, rng, convention=scn.sensing.convention)
        for n, i in enumerate(idx):
            out[i][0].append(tr.index)
            out[i][1].append(z[n])
    m, nn = config.channel_shape
    return [(ids, np.asarray(chs, dtype=np.complex64) if chs else np.zeros((0, m, nn), np.complex64))
            for ids, chs in out]
