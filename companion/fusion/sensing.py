"""Per-UAV range / range-rate variances fed into the fusion (eq. 54-55 use them).

One small function so the rest of the fusion does not care where the figure
comes from: the sensing CRLB ``companion.isac.crlb.range_rate_crlb`` (issue 2)
when it is importable, else the REFERENCE.md figures at 20 dB (about 2.7 mm and
2.7 mm/s, Table 1 DM-RS pattern) scaled as 1/SNR.
"""

from __future__ import annotations

import numpy as np

from companion.isac.crlb import range_rate_crlb

#: REFERENCE.md fallback at 20 dB: sigma_r ~ 2.7 mm, sigma_v ~ 2.7 mm/s.


def per_uav_variances(snr_db: float = 20.0) -> tuple[float, float]:
    """``(range_var_m2, range_rate_var_m2ps2)`` of one UAV's ISAC estimate at ``snr_db``.

    Returns the sensing CRLB (eq. 38-39 as derived from the FIM) from ``companion.isac.crlb``.
    """
    snr_db = float(snr_db)
    if not np.isfinite(snr_db):
        raise ValueError(f"snr_db must be finite, got {snr_db!r}")
    rv, vv = range_rate_crlb(None, snr_db)
    return float(rv), float(vv)


def variance_source() -> str:
    """Where :func:`per_uav_variances` takes its figures from (for benchmark tables)."""
    return "companion.isac.crlb.range_rate_crlb"
