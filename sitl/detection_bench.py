"""Detection benchmark (issue 14): Pd against SNR, achieved Pfa, batched latency.

Logic of ``scripts/bench_detection.py``. Echoes come from :mod:`sitl.echo` (the world's
stand-in for the radio), detection from :func:`companion.isac.detection.detect`.

- Pd: one target per channel, range uniform in ``[0, max_range_m)``, rate uniform in
  ``+-0.9 max_range_rate_mps``, per-RE SNR fixed; detected if a detection lies within
  half a resolution cell (2.44 m, 2.6 m/s). The integrated (coherent) SNR is the
  per-RE SNR + ``10 log10(M_J N_J)`` (+37.1 dB for Table 1). Reference: the ideal
  known-noise detector on the exact peak, ``Pd = Q_1(sqrt(2 SNR_int), sqrt(-2 ln Pfa))``
  (Marcum, nonfluctuating target).
- Pfa: per-cell crossing rate of the CA-CFAR threshold over noise-only maps (>= 1e5
  cells), and the detections per noise-only map of the whole chain.
- Latency: a 5-UAV cross formation (20 m spacing, 100 m, 25 m/s east) with 1..5
  obstacles 150-600 m ahead (RCS 1 m^2, radar-equation SNR, friends at 0.5 m^2),
  the 5 channels detected as one batch; median wall and CPU time, and the misses and
  extra detections against the distinct truth (friends at equal range merge).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.stats import ncx2

from companion.isac.cfar import CfarConfig, cfar_threshold
from companion.isac.detection import detect
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import _coarse_map, _plan
from companion.isac.snr import RadarEquationSnr
from sitl.echo import folded_range_m, synthesize_channel, synthesize_scene

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("out/bench_detection")
DEFAULT_SEED = 1414
DEFAULT_SNRS_DB: tuple[float, ...] = (-30.0, -28.0, -26.0, -24.0, -22.0, -20.0, -18.0, -10.0, 10.0)
FORMATION_ENU_M = np.array([[0, 0, 100.0], [20, 0, 100], [0, 20, 100], [-20, 0, 100], [0, -20, 100]])
FORMATION_VEL_MPS = np.tile([25.0, 0.0, 0.0], (5, 1))


def integrated_snr_db(snr_db, config: DmrsConfig) -> np.ndarray:
    """Coherent SNR of the whole frame, dB: per-RE SNR + 10 log10(M_J N_J)."""
    return np.asarray(snr_db, dtype=np.float64) + 10.0 * np.log10(config.n_dmrs_symbols * config.n_dmrs_subcarriers)


def ideal_pd(snr_db, pfa: float, config: DmrsConfig) -> np.ndarray:
    """Known-noise detector on the exact peak (Marcum Q_1), nonfluctuating target."""
    snr = 10.0 ** (integrated_snr_db(snr_db, config) / 10.0)
    return ncx2.sf(-2.0 * np.log(pfa), 2, 2.0 * snr)


def _cyc(a, b, period):
    d = np.abs(np.asarray(a) - b) % period
    return np.minimum(d, period - d)


@dataclass(frozen=True)
class PdPoint:
    snr_db: float
    integrated_snr_db: float
    trials: int
    pd: float
    pd_ideal: float
    false_per_map: float


def pd_curve(snrs_db, trials: int, rng: np.random.Generator, config: DmrsConfig | None = None,
             cfar: CfarConfig | None = None) -> list[PdPoint]:
    """Pd (and extra detections per map) against per-RE SNR; one batch of ``trials`` maps per point."""
    config = DmrsConfig.paper_table1() if config is None else config
    cfar = CfarConfig() if cfar is None else cfar
    half_r, half_v = config.max_range_m / config.n_dmrs_subcarriers / 2.0, 2.6
    out = []
    for snr in snrs_db:
        r = rng.uniform(0.0, config.max_range_m, trials)
        v = rng.uniform(-0.9, 0.9, trials) * config.max_range_rate_mps
        d = detect(synthesize_channel(r, v, config, float(snr), rng), config, cfar)
        hit = (_cyc(d.range_m, r[d.sensor_index], config.max_range_m) < half_r) \
            & (np.abs(d.range_rate_mps - v[d.sensor_index]) < half_v)
        found = np.zeros(trials, dtype=bool)
        found[d.sensor_index[hit]] = True
        out.append(PdPoint(float(snr), float(integrated_snr_db(snr, config)), trials,
                           float(found.mean()), float(ideal_pd(snr, cfar.pfa, config)),
                           float(np.count_nonzero(~hit) / trials)))
    return out


@dataclass(frozen=True)
class PfaResult:
    pfa_design: float
    cells: int
    crossings: int
    pfa_achieved: float
    ratio: float


def measure_pfa(pfa: float, min_cells: int, rng: np.random.Generator,
                config: DmrsConfig | None = None, batch: int = 16) -> PfaResult:
    """Per-cell crossing rate of the CA-CFAR threshold over noise-only maps (>= ``min_cells``)."""
    config = DmrsConfig.paper_table1() if config is None else config
    cfar = CfarConfig(pfa=pfa)
    plan = _plan(config, "physical", cfar.range_oversample, cfar.rate_oversample)
    cells = crossings = 0
    shape = (batch,) + config.channel_shape
    while cells < min_cells:
        z = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
        g = _coarse_map(z, plan)
        pw = (g.real**2 + g.imag**2).astype(np.float64)
        crossings += int(np.count_nonzero(pw > cfar_threshold(pw, cfar)))
        cells += pw.size
    achieved = crossings / cells
    return PfaResult(pfa, cells, crossings, achieved, achieved / pfa)


def noise_only_detections(maps: int, rng: np.random.Generator, config: DmrsConfig | None = None,
                          cfar: CfarConfig | None = None) -> float:
    """Detections per noise-only map of the whole chain (CFAR, local maxima, validation)."""
    config = DmrsConfig.paper_table1() if config is None else config
    shape = (maps,) + config.channel_shape
    z = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    return len(detect(z, config, cfar)) / maps


@dataclass(frozen=True)
class LatencyPoint:
    n_obstacles: int
    reps: int
    wall_ms_median: float
    cpu_ms_median: float
    passes_median: float
    detections_per_sensor: float
    missed_per_sensor: float
    extra_per_sensor: float


def latency(n_obstacles_list, reps: int, rng: np.random.Generator,
            config: DmrsConfig | None = None, cfar: CfarConfig | None = None) -> list[LatencyPoint]:
    """Batched detection of the 5-UAV formation with 1..5 obstacles (module doc)."""
    config = DmrsConfig.paper_table1() if config is None else config
    snr = RadarEquationSnr.for_config(config)
    out = []
    for n_obs in n_obstacles_list:
        wall, cpu, passes, n_det, missed, extra = [], [], [], [], [], []
        for _ in range(reps):
            ahead = rng.uniform(150.0, 600.0, n_obs)
            op = np.stack([ahead, rng.uniform(-60, 60, n_obs), rng.uniform(80, 120, n_obs)], axis=1)
            e = synthesize_scene(FORMATION_ENU_M, FORMATION_VEL_MPS, op, np.zeros((n_obs, 3)), rng,
                                 snr_db=snr, config=config)
            t0, c0 = time.perf_counter(), time.process_time()
            d = detect(e.channels, config, cfar)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            passes.append(d.passes)
            for p in range(e.channels.shape[0]):
                ok = e.present[p]
                truth = np.unique(np.round(np.stack([folded_range_m(e.range_m[p, ok], config),
                                                     e.range_rate_mps[p, ok]], axis=1), 1), axis=0)
                mine = d.sensor_index == p
                dr = _cyc(d.range_m[mine][None, :], truth[:, :1], config.max_range_m)
                dv = np.abs(d.range_rate_mps[mine][None, :] - truth[:, 1:])
                match = (dr < 2.44) & (dv < 2.6)
                n_det.append(int(mine.sum()))
                missed.append(int(np.count_nonzero(~match.any(axis=1))))
                extra.append(int(np.count_nonzero(~match.any(axis=0))))
        out.append(LatencyPoint(n_obs, reps, 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu)),
                                float(np.median(passes)), float(np.mean(n_det)), float(np.mean(missed)),
                                float(np.mean(extra))))
    return out


def _table(pd, pfas, noise_det, lat, load: str) -> str:
    lines = ["Pd against per-RE SNR (design Pfa %.0e, CA-CFAR, one target per map)" % CfarConfig().pfa,
             f"{'SNR/RE dB':>10} {'SNR int dB':>10} {'trials':>6} {'Pd':>6} {'Pd ideal':>8} {'extra/map':>9}"]
    for p in pd:
        lines.append(f"{p.snr_db:10.1f} {p.integrated_snr_db:10.1f} {p.trials:6d} {p.pd:6.3f} "
                     f"{p.pd_ideal:8.3f} {p.false_per_map:9.3f}")
    lines += ["", "Achieved per-cell Pfa of the CA-CFAR threshold, noise only",
              f"{'design':>8} {'cells':>10} {'crossings':>9} {'achieved':>10} {'ratio':>6}"]
    for f in pfas:
        lines.append(f"{f.pfa_design:8.0e} {f.cells:10d} {f.crossings:9d} {f.pfa_achieved:10.2e} {f.ratio:6.2f}")
    lines.append(f"whole chain at the design Pfa: {noise_det:.3f} detections per noise-only map")
    lines += ["", f"Latency, 5 UAVs batched (median; load: {load})",
              f"{'obstacles':>9} {'reps':>5} {'wall ms':>8} {'cpu ms':>7} {'passes':>6} "
              f"{'det/UAV':>7} {'miss/UAV':>8} {'extra/UAV':>9}"]
    for t in lat:
        lines.append(f"{t.n_obstacles:9d} {t.reps:5d} {t.wall_ms_median:8.2f} {t.cpu_ms_median:7.2f} "
                     f"{t.passes_median:6.1f} {t.detections_per_sensor:7.2f} {t.missed_per_sensor:8.3f} "
                     f"{t.extra_per_sensor:9.3f}")
    return "\n".join(lines)


def _plot(pd, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    x = [p.integrated_snr_db for p in pd]
    ax.plot(x, [p.pd for p in pd], "o-", label="CA-CFAR + cancellation (measured)")
    ax.plot(x, [p.pd_ideal for p in pd], "k--", label="ideal known-noise detector")
    ax.set_xlabel("integrated SNR, dB (per-RE + 37.1 dB)")
    ax.set_ylabel("Pd")
    ax.set_xlim(min(x) - 1, min(max(x), 30) + 1)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_detection", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--trials", type=int, default=200, help="maps per SNR point (default 200)")
    p.add_argument("--cells", type=int, default=1_000_000, help="noise-only cells per Pfa point (>= 1e5)")
    p.add_argument("--reps", type=int, default=20, help="latency repetitions per obstacle count")
    p.add_argument("--snr-db", type=float, nargs="+", default=list(DEFAULT_SNRS_DB))
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.cells < 100_000:
        print("error: cells: must be >= 100000", file=sys.stderr)
        return 2
    if args.trials < 1 or args.reps < 1:
        print("error: trials: must be >= 1 (and reps >= 1)", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    pd = pd_curve(args.snr_db, args.trials, rng)
    pfas = [measure_pfa(pfa, args.cells, rng) for pfa in (1e-3, 1e-4)]
    noise_det = noise_only_detections(100, rng)
    lat = latency([1, 2, 3, 4, 5], args.reps, rng)
    load = "loadavg %.2f %.2f %.2f, %d cpus" % (os.getloadavg() + (os.cpu_count() or 0,))
    table = _table(pd, pfas, noise_det, lat, load)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    _plot(pd, args.out / "pd_vs_snr.png")
    (args.out / "results.json").write_text(json.dumps({
        "seed": args.seed, "cfar": asdict(CfarConfig()), "load": load,
        "pd": [asdict(p) for p in pd], "pfa": [asdict(f) for f in pfas],
        "noise_only_detections_per_map": noise_det, "latency": [asdict(t) for t in lat],
    }, indent=2))
    (args.out / "table.txt").write_text(table + "\n")
    return 0
