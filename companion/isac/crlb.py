"""Cramer-Rao lower bound of range and range rate for the DM-RS radar (eq. 34-39).

Model (eq. 31, phase convention of :mod:`companion.isac.dmrs`)::

    z_mn = b exp(-j 2 pi (q_n df tau + s w_m Ts nu)) + noise,   noise ~ CN(0, sigma^2)

unknowns ``theta = (tau, nu, Re b, Im b)``, ``tau = 2 r / c``, ``nu = 2 r_dot fc / c``,
``SNR = |b|^2 / sigma^2`` per resource element. For a complex Gaussian mean the FIM
is ``J = (2 / sigma^2) Re(D^H D)`` with ``D = d mu / d theta`` ``[M_J N_J, 4]``
(eq. 34 with the expectation done). Eliminating the unknown gain (Schur complement
on ``b``) replaces the raw indices by centred ones, and the (tau, nu) cross term
``sum_mn (q_n - q_bar)(w_m - w_bar)`` is then exactly zero because the grid is a
product set. The closed form, for any (non-uniform) index sets::

    var(tau) >= 1 / (8 pi^2 SNR df^2 M_J sum_n (q_n - q_bar)^2)
    var(nu)  >= 1 / (8 pi^2 SNR Ts^2 N_J sum_m (w_m - w_bar)^2)
    var(r) = (c/2)^2 var(tau),  var(r_dot) = (c / (2 fc))^2 var(nu)

Table 1 at 20 dB: sqrt = 2.66 mm and 2.73 mm/s. The sign ``s`` does not matter.

Difference from the paper: eq. (38)-(39) as printed do not follow from eq.
(34)-(37). They use raw (uncentred) index sums, which is the FIM for a *known*
gain phase, and the real-Gaussian likelihood of eq. (32) (``2 sigma^2`` instead of
``sigma^2`` per complex sample), plus a stray ``xi^2`` next to SNR. Evaluated
literally (:func:`paper_printed_crlb`, ``xi = 1``) they give about half the true
variances (0.506x range, 0.504x range rate at any SNR for Table 1): a factor 2
too large from ``16 pi^2`` in place of ``32 pi^2`` (the real-Gaussian likelihood)
times a factor 1/3.95 too small from the raw sums (``sum q^2 = 3.95 sum (q -
q_bar)^2``; the bound ignores that the gain phase is unknown). A bound below the
true CRLB would make every estimator look worse than it is. Use
:func:`range_rate_crlb`.
"""

from __future__ import annotations

import numpy as np

from companion.constants import SPEED_OF_LIGHT_MPS
from companion.isac.dmrs import DmrsConfig
from companion.isac.snr import check_snr_db


def _as_out(x: np.ndarray):
    return float(x) if np.ndim(x) == 0 else x


def delay_doppler_crlb(config: DmrsConfig | None = None, snr_db=20.0):
    """CRLB of round-trip delay and Doppler shift (eq. 35-37, FIM-derived closed form).

    Returns ``(var_tau_s2, var_nu_hz2)``: floats for a scalar ``snr_db`` (per-RE, dB),
    arrays of its shape otherwise.
    """
    config = DmrsConfig.paper_table1() if config is None else config
    snr = 10.0 ** (check_snr_db(snr_db) / 10.0)
    q = config.dmrs_subcarrier_indices.astype(np.float64)
    w = config.dmrs_symbol_indices.astype(np.float64)
    s_q = float(np.sum((q - q.mean()) ** 2))
    s_w = float(np.sum((w - w.mean()) ** 2))
    k = 8.0 * np.pi**2 * snr
    var_tau = 1.0 / (k * config.subcarrier_spacing_hz**2 * w.size * s_q)
    var_nu = 1.0 / (k * config.symbol_duration_s**2 * q.size * s_w)
    return _as_out(var_tau), _as_out(var_nu)


def range_rate_crlb(config: DmrsConfig | None = None, snr_db=20.0):
    """CRLB of range and range rate, ``(range_var_m2, range_rate_var_m2ps2)`` (eq. 38-39, corrected).

    Closed form for the true non-uniform DM-RS pattern (module docstring):
    ``var_r = c^2 / (32 pi^2 SNR df^2 M_J sum(q - q_bar)^2)``,
    ``var_v = c^2 / (32 pi^2 SNR fc^2 Ts^2 N_J sum(w - w_bar)^2)``; ``snr_db`` is the
    per-resource-element SNR (dB, scalar -> floats, array -> arrays).
    """
    config = DmrsConfig.paper_table1() if config is None else config
    var_tau, var_nu = delay_doppler_crlb(config, snr_db)
    c = SPEED_OF_LIGHT_MPS
    var_r = (c / 2.0) ** 2 * np.asarray(var_tau)
    var_v = (c / (2.0 * config.carrier_frequency_hz)) ** 2 * np.asarray(var_nu)
    return _as_out(var_r), _as_out(var_v)


def paper_printed_crlb(config: DmrsConfig | None = None, snr_db=20.0, xi: float = 1.0):
    """Eq. (38)-(39) evaluated literally, for comparison only (not a valid bound).

    Reading: sums over (m, n) of the raw indices, denominator
    ``16 xi^2 pi^2 SNR df^2 (sum q^2 sum w^2 - sum q^2 w^2)``. Returns
    ``(range_var_m2, range_rate_var_m2ps2)``.
    """
    config = DmrsConfig.paper_table1() if config is None else config
    snr = 10.0 ** (check_snr_db(snr_db) / 10.0)
    q = config.dmrs_subcarrier_indices.astype(np.float64)
    w = config.dmrs_symbol_indices.astype(np.float64)
    mj, nj = w.size, q.size
    sq2 = mj * np.sum(q**2)                 # sum_{m,n} q_n^2
    sw2 = nj * np.sum(w**2)                 # sum_{m,n} w_m^2
    sqw = np.sum(q**2) * np.sum(w**2)       # sum_{m,n} q_n^2 w_m^2
    c = SPEED_OF_LIGHT_MPS
    den = 16.0 * xi**2 * np.pi**2 * snr * (sq2 * sw2 - sqw)
    var_r = c**2 * sw2 / (den * config.subcarrier_spacing_hz**2)
    var_v = c**2 * sq2 / (den * config.carrier_frequency_hz**2 * config.symbol_duration_s**2)
    return _as_out(var_r), _as_out(var_v)
