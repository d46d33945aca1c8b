"""ISAC sensing chain: 5G NR DM-RS radar range/range-rate estimation (Section III-A, eq. 25-39).

Modules
-------
- :mod:`companion.isac.dmrs`: the DM-RS resource grid (TS 38.211) and :class:`DmrsConfig`
  (the paper's Table 1 by default), with the unambiguous range and range-rate region.
- :mod:`companion.isac.snr`: per-resource-element SNR models (fixed, radar equation).
- :mod:`companion.isac.crlb`: CRLB of range and range rate from the FIM (eq. 34-37).
- :mod:`companion.isac.estimators`: the ``paper`` (eq. 27-30) and ``refined`` estimators.
- :mod:`sitl.bench_sensing`: the Monte Carlo benchmark (``skyweave bench-sensing``).
- :mod:`companion.isac.cfar`: 2-D CA-CFAR on the zero-padded range-Doppler map.
- :mod:`companion.isac.detection`: label-free multi-target detection (CFAR, successive
  cancellation, joint ML refinement, alias flags), batched over UAVs.

The echo synthesis (eq. 26/31, and the scene model with every reflector in view) that
stands in for the radio lives in :mod:`sitl.echo`.
"""

from companion.isac.dmrs import DmrsConfig

__all__ = ["DmrsConfig"]
