"""DM-RS radar echo synthesis: the channel matrix of eq. (26)/(31). Stands in for the radio.

After the receiver divides the received DM-RS symbols by the transmitted ones
(eq. 26), each UAV holds the ``[M_J, N_J]`` channel matrix (rows: DM-RS OFDM
symbols at their true, non-uniform indices ``w``; columns: DM-RS subcarriers
``q``)::

    z[m, n] = b exp(-j (alpha_n r + s beta_m r_dot)) + noise,  noise ~ CN(0, sigma^2)

with ``alpha_n = 4 pi df q_n / c``, ``beta_m = 4 pi fc Ts w_m / c`` and the
Doppler sign ``s`` of :func:`companion.isac.dmrs.doppler_sign` (``+1``
"physical": a receding target has a negative Doppler shift; ``-1`` "paper":
eq. 26 as printed). The per-resource-element SNR is ``|b|^2 / sigma^2`` (eq. 31,
``|A_mn| = 1`` for the QPSK DM-RS). Like the paper, the model has a single
point target, no range migration within the 1.25 ms frame, and no
inter-symbol interference beyond the cyclic prefix.

Everything is vectorised over a leading batch (UAVs, Monte Carlo trials) and all
randomness comes from the caller's ``numpy.random.Generator``.
"""

from __future__ import annotations

import numpy as np

from companion.isac.dmrs import DmrsConfig, check_in_region, doppler_sign
from companion.isac.snr import SnrModel, check_snr_db


def channel_mean(range_m, range_rate_mps, gain, config: DmrsConfig | None = None,
                 convention: str = "physical") -> np.ndarray:
    """Noise-free channel matrix ``g_mn`` of eq. (33), ``[..., M_J, N_J] complex128``.

    ``range_m`` (m), ``range_rate_mps`` (m/s, d(range)/dt) and the complex gain
    ``gain`` (``b = xi A``) broadcast to a batch shape ``[...]``. No region check:
    this is the model function the FIM is built from (use :func:`synthesize_channel`
    for echoes).
    """
    config = DmrsConfig.paper_table1() if config is None else config
    s = doppler_sign(convention)
    r, v, g = np.broadcast_arrays(np.asarray(range_m, dtype=np.float64),
                                  np.asarray(range_rate_mps, dtype=np.float64),
                                  np.asarray(gain, dtype=np.complex128))
    ph_n = np.exp(-1j * r[..., None] * config.range_phase_rad_per_m)              # [..., N_J]
    ph_m = np.exp(-1j * s * v[..., None] * config.range_rate_phase_rad_per_mps)   # [..., M_J]
    return (g[..., None, None] * ph_m[..., :, None]) * ph_n[..., None, :]


def synthesize_channel(range_m, range_rate_mps, config: DmrsConfig | None = None,
                       snr_db: float | np.ndarray | SnrModel = 20.0,
                       rng: np.random.Generator | None = None, *, gain=None,
                       convention: str = "physical") -> np.ndarray:
    """Noisy DM-RS channel matrices of eq. (26)/(31), ``[..., M_J, N_J] complex128``.

    Parameters
    ----------
    range_m, range_rate_mps:
        true range (m) and range rate (m/s, positive receding), any broadcastable
        shape ``[...]`` (e.g. ``[P]`` UAVs); must lie in the unambiguous region of
        ``config`` (``ValueError`` otherwise, never a wrap).
    config:
        :class:`DmrsConfig` (default: the paper's Table 1).
    snr_db:
        per-resource-element SNR in dB (scalar or ``[...]``), or an SNR model with
        ``snr_db(range_m)`` such as :class:`companion.isac.snr.RadarEquationSnr`.
    rng:
        the run's ``numpy.random.Generator`` (required: the only randomness source).
    gain:
        complex gain ``b`` (``[...]``). Default: ``|b| = sqrt(SNR)`` with unit noise
        variance and a uniform random phase from ``rng``. If given, the noise
        variance is ``|b|^2 / SNR``.
    convention:
        Doppler sign convention, "physical" (default) or "paper".
    """
    config = DmrsConfig.paper_table1() if config is None else config
    if not isinstance(config, DmrsConfig):
        raise ValueError(f"config must be a DmrsConfig, got {type(config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator (the run's seeded source)")
    doppler_sign(convention)
    r, v = check_in_region(range_m, range_rate_mps, config)
    if isinstance(snr_db, SnrModel):
        snr = check_snr_db(snr_db.snr_db(r))
    else:
        snr = check_snr_db(snr_db)
    shape = np.broadcast_shapes(r.shape, v.shape, snr.shape,
                                () if gain is None else np.shape(gain))
    r, v, snr = (np.broadcast_to(x, shape) for x in (r, v, snr))
    snr_lin = 10.0 ** (snr / 10.0)
    if gain is None:
        phase = rng.uniform(0.0, 2.0 * np.pi, size=shape)
        b = np.sqrt(snr_lin) * np.exp(1j * phase)
        noise_var = np.ones(shape)
    else:
        b = np.broadcast_to(np.asarray(gain, dtype=np.complex128), shape)
        if not np.all(np.isfinite(b)):
            raise ValueError("gain must be finite")
        if np.any(np.abs(b) == 0.0):
            raise ValueError("gain must be non-zero")
        noise_var = np.abs(b) ** 2 / snr_lin
    z = channel_mean(r, v, b, config, convention)
    std = np.sqrt(noise_var / 2.0)[..., None, None]
    noise = rng.standard_normal(z.shape + (2,))
    z += std * (noise[..., 0] + 1j * noise[..., 1])
    return z
