"""Label-free multi-target detection on the DM-RS range-Doppler map (issue 14, item 2).

Input: the channel matrices of eq. (26) of P UAVs, ``[P, M_J, N_J] complex``, each
the sum of every reflector in view (:func:`sitl.echo.synthesize_scene`). Output: a
:class:`DetectionBatch`, an unlabelled detection list per sensor (range, range
rate, SNR, CRLB variances, alias flags). No truth, no object identity.

Chain (one vectorised pass over all UAVs per step):

1. Map: the zero-padded periodogram grid of the ``refined`` estimator
   (:func:`companion.isac.estimators._coarse_map`, same plan, same cells: range
   step ``max_range_m / (2 N_J)``, rate step about half the resolution).
2. CA-CFAR (cell averaging, square-law, exponential noise): for the cell under test
   the training cells are those of the same parity on both axes (the grid is
   oversampled 2x, so same-parity cells sit one resolution cell apart and are
   nearly independent), inside a window of ``guard + train`` resolution cells per
   side minus the guard box. Threshold ``T = alpha / N * sum(train)`` with
   ``alpha = N (Pfa^(-1/N) - 1)`` (REFERENCE.md), ``N`` counted per cell (the rate
   axis is cut at its edges, the range axis is circular). A detection is a local
   maximum (3 x 3) above ``T``.
3. Successive cancellation: per pass, every UAV takes the candidates within
   ``same_pass_window_db`` of its strongest (above the -5 dB Doppler grating lobe
   of the pos3 pattern, so a pass never accepts a lobe of its own strongest
   target); their fitted echoes are cancelled and CFAR runs again on the residual
   map (so sidelobes of strong friends vanish instead of being detected, and weak
   targets masked in the training cells re-appear), at most ``max_passes`` times.
   Fast path (``method="fast"``, default): the map is computed once; a fitted echo
   is cancelled in the map domain by its closed-form template (the map of a rank-1
   echo is the outer product of the rate DFT of ``exp(-j b_c v)`` and the zero-padded
   IFFT of ``exp(-j a_c r)``: exact, the map is linear); the joint refinement runs on all sensors at
   once, one padded block per sensor, each sensor to its own convergence
   (:mod:`companion.isac.block_fit`: each sensor gets the model it gets alone); a sensor
   leaves the loop at its fixed point, the first pass that does not grow its detection count (new
   candidates all rejected: the refit starts from, and returns to, the previous fit, so every later
   pass would repeat it; or a swap, new kept and old dropped, which can cycle around an unresolved
   friend pair); the loop stops when no sensor is left. Every candidate is fitted, also one within
   a resolution cell of a fitted echo: session 6's "residue" rule (such a candidate 10 dB or more
   below the fitted echo was not re-added) suppressed real second echoes of close obstacle pairs
   (0.3 cell apart at 20 dB: one merged, biased fit and an unfitted echo that inflated the sensor's
   residual noise estimate, so every detection of that sensor lost about 10 dB of SNR and its
   variances grew 10x): the 5-obstacle tracking regression of session 6 (docs/tracking.md).
   ``method="reference"``: the session-5 loop
   (:mod:`companion.isac.detection_reference`, the map recomputed from the channel
   residual every pass, no skip, no fixed-point stop), kept to check the fast path.
4. Joint ML refinement after every pass (:func:`_joint_refine`): parallel Newton
   sweeps, the estimator's step (:func:`companion.isac.estimators._newton_step`)
   on each detection's own residual (the other echoes of its sensor at their
   current fits, computed from separable cross sums, no per-detection copies),
   until nothing moves by ``sweep_tolerance`` grid steps. Close peaks do not bias
   each other, and a strong echo leaves no residual above the noise. Then each
   detection must pass the known-noise test at the design Pfa and must not
   duplicate a stronger one within half a resolution cell (:func:`_validated`).
5. SNR: ``|g|^2 / sigma^2`` with ``sigma^2`` from the final residual energy
   (``M_J N_J - 2 K`` degrees of freedom), noise bias removed, clipped to the
   accepted range. Variances: the single-target CRLB at that SNR (deviation: close
   peaks have a larger true bound).
6. Alias flags. Rate: the matched power at the detection's range over the whole
   exact Doppler period ``c / (2 fc Ts)`` outside the unambiguous region; if an
   outside rate fits within ``alias_margin_db`` of the inside one (or better), or
   the estimate lies outside the region, the detection is ``rate_alias``; if the
   outside rate fits better it is the reported ``range_rate_mps`` (the ML over the
   period) and the inside one goes to ``alt_range_rate_mps``. Range: a folded echo
   is exactly identical to an in-range one (comb of 2); with
   ``range_alias_snr_model`` (the SNR of the weakest plausible reflector vs range,
   e.g. ``RadarEquationSnr(rcs_m2=0.01)``) a detection weaker than that model at its
   range is ``range_alias`` (too weak to be that close). Both set ``possibly_aliased``.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from companion.isac.cfar import CfarConfig, cfar_threshold, local_max_at
from companion.isac.detection_records import Detection, DetectionBatch
from companion.isac.detection_reference import detect_reference
from companion.isac.dmrs import DmrsConfig, doppler_sign
from companion.isac.estimators import _check_channels, _check_config, _coarse_map, _plan, _single_thread_blas
from companion.isac.refine_jit import refine_compiled
from companion.isac.multi_fit import _alias_plan, _alias_ratio, _echo, _finish, _parabolic, _residual, _validated
from companion.isac.snr import SnrModel

__all__ = ["DETECT_METHODS", "Detection", "DetectionBatch", "detect"]

#: ``detect(method=...)``: the fast path (default) and the session-5 reference loop.
DETECT_METHODS: tuple[str, ...] = ("fast", "reference")


def detect(channels, config: DmrsConfig | None = None, cfar: CfarConfig | None = None, *,
           convention: str = "physical",
           range_alias_snr_model: SnrModel | None = None, method: str = "fast") -> DetectionBatch:
    """Detect every reflector in a batch of channel matrices ``[P, M_J, N_J]`` (module doc).

    ``method``: "fast" (default) or "reference" (module doc, step 3).
    Raises ``ValueError`` on a bad shape, non-finite samples or a zero channel (as
    :func:`companion.isac.estimators.estimate_arrays`). Deterministic (no randomness).
    """
    config = _check_config(config)
    cfar = CfarConfig() if cfar is None else cfar
    if not isinstance(cfar, CfarConfig):
        raise ValueError(f"cfar must be a CfarConfig, got {type(cfar).__name__}")
    if method not in DETECT_METHODS:
        raise ValueError(f"method must be one of {DETECT_METHODS}, got {method!r}")
    doppler_sign(convention)
    if range_alias_snr_model is not None and not isinstance(range_alias_snr_model, SnrModel):
        raise ValueError("range_alias_snr_model must be an SnrModel (snr_db(range_m)) or None")
    z = _check_channels(channels, config, batched=True)
    run = _detect_fast if method == "fast" else detect_reference
    with _single_thread_blas():
        return run(z, config, cfar, convention, range_alias_snr_model)


def _residual_maps(full, plan, sen, r, v, g, live) -> np.ndarray:
    """``[L, D, K] complex64``: the coarse maps ``full`` of the sensors ``live`` ``[L]`` minus the
    map (:func:`companion.isac.estimators._coarse_map`) of each one's fitted echoes (step 3: the map
    of a rank-1 echo is the outer product of its rate DFT and its zero-padded range IFFT, exact by
    linearity)."""
    out = full[live]
    mine = np.isin(sen, live)
    if not mine.any():
        return out
    em, un = _echo(plan, r[mine], v[mine], g[mine])                         # [C, M], [C, N]
    rate = (plan.rate_dft64 @ em.T.astype(np.complex64))                    # [D, C]
    rng = scipy.fft.ifft(un.astype(np.complex64), n=plan.n_fft, axis=-1)   # [C, K]
    sm = sen[mine]
    for i, p in enumerate(live):
        idx = np.nonzero(sm == p)[0]
        if idx.size:
            out[i] -= rate[:, idx] @ rng[idx]
    return out


def _refine(z, plan, sen, r, v, g, act, cfar: CfarConfig):
    """Joint refinement (:func:`companion.isac.refine_jit.refine_compiled`, the compiled sweep of
    :func:`companion.isac.block_fit.refine_blocks`, each sensor to its own stop) of the detections
    ``act`` ``[C] bool``; updates ``r, v, g`` in place."""
    k = np.nonzero(act)[0]
    if k.size:
        r[k], v[k], g[k] = refine_compiled(z, plan, sen[k], r[k], v[k], cfar.max_sweeps, cfar.sweep_tolerance)


def _still_live(cand_sensors, sen, keep, new) -> np.ndarray:
    """Sensors of ``cand_sensors`` not at their fixed point (step 3): those whose number of
    detections grew in this pass. A sensor whose new candidates were all rejected has its previous
    fit back (the refit starts there), so every later pass would repeat the same candidates and the
    same rejection; one that only swapped detections (new kept, old dropped, e.g. around an
    unresolved friend pair) would cycle. Strict growth bounds the passes by ``max_detections``."""
    n = int(max(cand_sensors.max(initial=-1), sen.max(initial=-1))) + 1
    gained = np.bincount(sen[keep & new], minlength=n) - np.bincount(sen[~keep & ~new], minlength=n)
    return cand_sensors[gained[cand_sensors] > 0]


def _detect_fast(z, config, cfar: CfarConfig, convention, range_model) -> DetectionBatch:
    plan = _plan(config, convention, cfar.range_oversample, cfar.rate_oversample)
    n_sensors = z.shape[0]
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
    full = _coarse_map(z, plan)                                           # [P, D, K] complex64
    resid = z
    live = np.arange(n_sensors)         # sensors whose residual changed in the last pass
    for _ in range(cfar.max_passes):
        sub = _residual_maps(full, plan, sen, r, v, g, live)
        power = sub.real**2 + sub.imag**2
        count = np.bincount(sen, minlength=n_sensors)
        hit = (power > cfar_threshold(power, cfar)) & in_region[None, :, None]
        hit &= (count[live] < cfar.max_detections)[:, None, None]
        li, di, ki = np.nonzero(hit)
        peak = local_max_at(power, li, di, ki)       # the 3 x 3 local-maximum rule at the crossings only
        li, di, ki = li[peak], di[peak], ki[peak]
        if li.size == 0:
            break
        pw = power[li, di, ki]
        dk, dd = _parabolic(power, li, di, ki, squared=True)
        pi = live[li]
        r0 = (ki + dk) * plan.range_step_m
        v0 = plan.rates_mps[di] + dd * plan.rate_step_mps
        # the window counts every candidate (a residue peak keeps its own Doppler lobes out)
        strongest = np.zeros(n_sensors)
        np.maximum.at(strongest, pi, pw)
        keep = pw >= window * strongest[pi]
        pi, pw, r0, v0 = pi[keep], pw[keep], r0[keep], v0[keep]
        if pi.size == 0:
            break
        passes += 1
        # strongest first within each sensor, capped at the remaining room
        order = np.lexsort((-pw, pi))
        pi, r0, v0 = pi[order], r0[order], v0[order]
        rank = np.arange(pi.size) - np.searchsorted(pi, pi)
        ok = rank < cfar.max_detections - count[pi]
        pi, r0, v0 = pi[ok], r0[ok], v0[ok]
        n_before = sen.size
        alt = np.concatenate([alt, np.full(pi.size, np.nan)])
        sen = np.concatenate([sen, pi])
        r = np.concatenate([r, r0])
        v = np.concatenate([v, v0])
        g = np.concatenate([g, np.zeros(pi.size, dtype=np.complex128)])
        new = np.arange(sen.size) >= n_before
        # joint refinement of the sensors that got new detections (the others are unchanged)
        act = np.isin(sen, pi)
        _refine(z, plan, sen, r, v, g, act, cfar)
        resid = _residual(z, plan, sen, r, v, g)
        # a Doppler-aliased echo is fitted at its true rate now, before its in-region
        # lobes can be taken for targets of their own in later passes
        cand = np.nonzero(act & np.isnan(alt))[0]
        ratio, best, spread = _alias_ratio(resid, plan, ap, sen[cand], r[cand], v[cand], g[cand])
        switch = ratio > 1.0 + spread
        if np.any(switch):
            better = cand[switch]
            alt[better] = v[better]
            v[better] = ap.rates_mps[best[switch]]
            _refine(z, plan, sen, r, v, g, act, cfar)
            resid = _residual(z, plan, sen, r, v, g)
        keep = _validated(resid, plan, sen, r, v, g, cfar.pfa)
        live = _still_live(np.unique(pi), sen, keep, new)
        if not np.all(keep):
            sen, r, v, g, alt = sen[keep], r[keep], v[keep], g[keep], alt[keep]
            act = np.isin(sen, pi)
            _refine(z, plan, sen, r, v, g, act, cfar)
            resid = _residual(z, plan, sen, r, v, g)
        if live.size == 0:
            break
    return _finish(resid, config, plan, ap, cfar, range_model, n_sensors, passes, sen, r, v, g, alt)
