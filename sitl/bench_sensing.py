"""Monte Carlo benchmark of the ISAC range / range-rate estimators against the CRLB.

``skyweave bench-sensing`` and ``scripts/bench_sensing.py`` run :func:`main`.
For every SNR point (default -20 ... 30 dB in 5 dB steps) it draws ``--trials``
targets uniformly in the unambiguous region of the paper's Table 1 configuration
(range ``[0, 624.6) m``, range rate ``[-100.2, 100.2) m/s``), synthesises the
echo (:func:`sitl.echo.synthesize_channel`, one seeded generator for the run),
runs every estimator on every channel one at a time (timing each call), and
prints per SNR and estimator: RMSE of range and range rate, sqrt(CRLB), their
ratio, the bias, and the median time of one estimate; then the median time of a
batched estimate of 5 UAVs, and the threshold SNR of ``refined``. Writes
``rmse_vs_snr.png`` and ``results.json`` into ``--out`` (default ``out/bench_sensing``).

Range errors are taken modulo the exact range period ``max_range_m`` (the channel
of range ``r`` and ``r + max_range_m`` is identical, so a target at 0.001 m
reported at 624.566 m is a 2 mm error, not 624 m). Range-rate errors are plain
differences (the region edge is not a period).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from companion.isac.crlb import range_rate_crlb
from companion.isac.dmrs import DmrsConfig
from companion.isac.estimators import METHODS, estimate, estimate_arrays
from sitl.echo import synthesize_channel
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page

#: Required ratio RMSE / sqrt(CRLB) of ``refined`` at every SNR >= 0 dB (issue 2).
RATIO_LIMIT: float = 1.15
DEFAULT_SNRS_DB: tuple[float, ...] = tuple(float(s) for s in range(-20, 31, 5))
DEFAULT_SEED: int = 20240917
DEFAULT_OUT = Path("out") / "bench_sensing"


@dataclass(frozen=True)
class BenchRow:
    """One (SNR, method) point of the benchmark."""

    snr_db: float
    method: str
    trials: int
    range_rmse_m: float
    range_rate_rmse_mps: float
    range_bias_m: float
    range_rate_bias_mps: float
    range_crlb_std_m: float
    range_rate_crlb_std_mps: float
    median_time_ms: float

    @property
    def range_ratio(self) -> float:
        return self.range_rmse_m / self.range_crlb_std_m

    @property
    def range_rate_ratio(self) -> float:
        return self.range_rate_rmse_mps / self.range_rate_crlb_std_mps


@dataclass(frozen=True)
class BenchResult:
    rows: tuple[BenchRow, ...]
    seed: int
    trials: int
    batch5_median_ms: float
    single_median_ms: float
    config: DmrsConfig = field(default_factory=DmrsConfig.paper_table1)
    batch5_min_ms: float = float("nan")
    single_min_ms: float = float("nan")
    load_average: tuple[float, float, float] = (float("nan"),) * 3

    def method_rows(self, method: str) -> list[BenchRow]:
        return sorted((r for r in self.rows if r.method == method), key=lambda r: r.snr_db)


def threshold_snr_db(rows: list[BenchRow], limit: float = RATIO_LIMIT) -> tuple[float | None, float | None]:
    """``(lowest SNR from which every higher SNR meets limit, highest SNR that fails)``.

    Either may be ``None`` (nothing meets / nothing fails in the tested range).
    """
    rows = sorted(rows, key=lambda r: r.snr_db)
    ok = [r.range_ratio <= limit and r.range_rate_ratio <= limit for r in rows]
    fail = [r.snr_db for r, g in zip(rows, ok) if not g]
    worst = max(fail) if fail else None
    good = [r.snr_db for r in rows if worst is None or r.snr_db > worst]
    return (min(good) if good else None), worst


def run_benchmark(trials: int = 500, snrs_db=DEFAULT_SNRS_DB, seed: int = DEFAULT_SEED,
                  methods=METHODS, config: DmrsConfig | None = None,
                  timing_reps: int = 200, progress: bool = True) -> BenchResult:
    """Run the Monte Carlo; see the module docstring. ``trials`` per SNR point."""
    from tqdm import tqdm


    config = DmrsConfig.paper_table1() if config is None else config
    if int(trials) < 2:
        raise ValueError(f"trials must be >= 2, got {trials}")
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; choose from {METHODS}")
    rng = np.random.default_rng(seed)
    r_lo, r_hi = config.range_limits_m
    v_lo, v_hi = config.range_rate_limits_mps
    period = config.max_range_m
    rows: list[BenchRow] = []
    bar = tqdm(total=len(snrs_db) * len(methods) * trials, disable=not progress,
               desc="bench-sensing", unit="est", leave=False)
    for snr in snrs_db:
        r_true = rng.uniform(r_lo, r_hi, trials)
        v_true = rng.uniform(v_lo, v_hi, trials)
        z = synthesize_channel(r_true, v_true, config, float(snr), rng)
        var_r, var_v = range_rate_crlb(config, float(snr))
        for method in methods:
            r_est = np.empty(trials)
            v_est = np.empty(trials)
            times = np.empty(trials)
            for i in range(trials):
                t0 = time.perf_counter()
                e = estimate(z[i], config, method)
                times[i] = time.perf_counter() - t0
                r_est[i], v_est[i] = e.range_m, e.range_rate_mps
                bar.update(1)
            er = (r_est - r_true + period / 2.0) % period - period / 2.0
            ev = v_est - v_true
            rows.append(BenchRow(
                snr_db=float(snr), method=method, trials=int(trials),
                range_rmse_m=float(np.sqrt(np.mean(er**2))),
                range_rate_rmse_mps=float(np.sqrt(np.mean(ev**2))),
                range_bias_m=float(np.mean(er)), range_rate_bias_mps=float(np.mean(ev)),
                range_crlb_std_m=float(np.sqrt(var_r)), range_rate_crlb_std_mps=float(np.sqrt(var_v)),
                median_time_ms=float(1e3 * np.median(times))))
    bar.close()
    # timing of the speed targets on fixed 20 dB channels (5 UAVs batched, 1 alone)
    z5 = synthesize_channel(rng.uniform(r_lo, r_hi, 5), rng.uniform(v_lo, v_hi, 5), config, 20.0, rng)
    t5, t1 = [], []
    estimate_arrays(z5, config)
    for _ in range(timing_reps):
        t0 = time.perf_counter()
        estimate_arrays(z5, config)
        t5.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        estimate(z5[0], config)
        t1.append(time.perf_counter() - t0)
    try:
        load = tuple(float(x) for x in os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        load = (float("nan"),) * 3
    return BenchResult(tuple(rows), int(seed), int(trials), float(1e3 * np.median(t5)),
                       float(1e3 * np.median(t1)), config, float(1e3 * np.min(t5)),
                       float(1e3 * np.min(t1)), load)


def format_table(result: BenchResult) -> str:
    """The printed table (plain text, one line per SNR and estimator) and the summary."""
    head = (f"{'SNR dB':>6} {'method':>8} {'rng RMSE m':>11} {'sqrtCRLB m':>11} {'ratio':>8} "
            f"{'bias m':>9} {'vel RMSE m/s':>12} {'sqrtCRLB m/s':>12} {'ratio':>8} {'bias m/s':>9} "
            f"{'t med ms':>8}")
    lines = [head, "-" * len(head)]
    for r in sorted(result.rows, key=lambda r: (r.snr_db, METHODS.index(r.method))):
        lines.append(
            f"{r.snr_db:6.1f} {r.method:>8} {r.range_rmse_m:11.4g} {r.range_crlb_std_m:11.4g} "
            f"{r.range_ratio:8.3f} {r.range_bias_m:9.2g} {r.range_rate_rmse_mps:12.4g} "
            f"{r.range_rate_crlb_std_mps:12.4g} {r.range_rate_ratio:8.3f} {r.range_rate_bias_mps:9.2g} "
            f"{r.median_time_ms:8.3f}")
    cfg = result.config
    lines.append("")
    lines.append(f"trials per point {result.trials}, seed {result.seed}; region: range [0, {cfg.max_range_m:.1f}) m, "
                 f"range rate [{-cfg.max_range_rate_mps:.1f}, {cfg.max_range_rate_mps:.1f}) m/s; "
                 f"paper bins {cfg.range_bin_m:.3f} m, {cfg.range_rate_bin_mps:.3f} m/s")
    lines.append(f"speed (refined, {cfg.n_dmrs_symbols}x{cfg.n_dmrs_subcarriers} channel): one estimate "
                 f"{result.single_median_ms:.3f} ms median (target <= 3 ms), 5 UAVs batched "
                 f"{result.batch5_median_ms:.3f} ms median (target <= 10 ms); minima "
                 f"{result.single_min_ms:.3f} / {result.batch5_min_ms:.3f} ms; load average "
                 f"{result.load_average[0]:.2f} on {os.cpu_count()} cores")
    refined = result.method_rows("refined")
    if refined:
        lo, worst = threshold_snr_db(refined)
        ok0 = all(r.range_ratio <= RATIO_LIMIT and r.range_rate_ratio <= RATIO_LIMIT
                  for r in refined if r.snr_db >= 0.0)
        tested = f"[{refined[0].snr_db:g}, {refined[-1].snr_db:g}] dB"
        if worst is None:
            thr = f"no breakdown in the tested range {tested}: threshold SNR below {refined[0].snr_db:g} dB"
        elif lo is None:
            thr = f"ratio > {RATIO_LIMIT} at every tested SNR"
        else:
            thr = f"threshold SNR {lo:g} dB (ratio <= {RATIO_LIMIT} at every SNR >= {lo:g} dB; fails at {worst:g} dB)"
        lines.append(f"refined: {thr}; requirement ratio <= {RATIO_LIMIT} at every SNR >= 0 dB: "
                     f"{'MET' if ok0 else 'NOT MET'}")
    return "\n".join(lines)


def plot(result: BenchResult, path: Path) -> Path:
    """Write the RMSE-vs-SNR PNG (range and range rate, with sqrt(CRLB) and bin/sqrt(12))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result.config
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    styles = {"refined": dict(marker="o", color="C0"), "paper": dict(marker="s", color="C3")}
    for ax, kind in zip(axes, ("range", "rate")):
        crlb_x, crlb_y = [], []
        for method in METHODS:
            rows = result.method_rows(method)
            if not rows:
                continue
            x = [r.snr_db for r in rows]
            y = [r.range_rmse_m if kind == "range" else r.range_rate_rmse_mps for r in rows]
            ax.semilogy(x, y, label=f"{method} RMSE", **styles.get(method, {}))
            crlb_x = x
            crlb_y = [r.range_crlb_std_m if kind == "range" else r.range_rate_crlb_std_mps for r in rows]
        ax.semilogy(crlb_x, crlb_y, "k--", label="sqrt(CRLB)")
        floor = (cfg.range_bin_m if kind == "range" else cfg.range_rate_bin_mps) / np.sqrt(12.0)
        ax.axhline(floor, color="0.5", ls=":", label="FFT bin / sqrt(12)")
        ax.set_xlabel("per-RE SNR (dB)")
        ax.set_ylabel("range RMSE (m)" if kind == "range" else "range-rate RMSE (m/s)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"DM-RS ISAC estimators vs CRLB (Table 1, {result.trials} trials/point, seed {result.seed})")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="skyweave bench-sensing",
        description="Monte Carlo of the DM-RS ISAC range/range-rate estimators against the CRLB "
                    "(paper Table 1 configuration). Prints a table; writes a PNG and results.json.")
    p.add_argument("--trials", type=int, default=500, help="trials per SNR point (default 500)")
    p.add_argument("--snr-db", type=float, nargs="+", default=list(DEFAULT_SNRS_DB),
                   help="SNR points in dB (default -20 ... 30 step 5)")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"seed of the run (default {DEFAULT_SEED})")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--timing-reps", type=int, default=200, help="repetitions of the speed timing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_docs_flag(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.trials < 2:
        parser.error("--trials must be >= 2")
    result = run_benchmark(trials=args.trials, snrs_db=tuple(args.snr_db), seed=args.seed,
                           methods=tuple(args.methods), timing_reps=max(1, args.timing_reps),
                           progress=not args.no_progress)
    text = format_table(result)
    print(text)
    out: Path = args.out
    png = plot(result, out / "rmse_vs_snr.png")
    data = {
        "seed": result.seed, "trials": result.trials,
        "single_median_ms": result.single_median_ms, "batch5_median_ms": result.batch5_median_ms,
        "single_min_ms": result.single_min_ms, "batch5_min_ms": result.batch5_min_ms,
        "load_average": list(result.load_average),
        "rows": [asdict(r) | {"range_ratio": r.range_ratio, "range_rate_ratio": r.range_rate_ratio}
                 for r in result.rows],
    }
    (out / "results.json").write_text(json.dumps(data, indent=2))
    print(f"wrote {png} and {out / 'results.json'}")
    if args.docs:
        write_bench_page(bench_page_path("sensing"), "Sensing benchmark: DM-RS range/range-rate estimators vs the CRLB",
                         command_line("scripts/skyweave bench-sensing", argv), text, plots=[png])
    return 0
