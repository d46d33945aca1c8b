"""``skyweave reproduce``: the paper's Section VI, its complexity and overhead claims, in one command.

Writes into ``--out`` (default ``out/reproduce``): the run folders ``mission_*`` of the single runs,
every figure of Section VI (Fig. 6, 7, v, 8, 9, 10, 11, 13, 14, 15, 16, 17, 18 and the
VFEO-during-avoidance figures), ``figures.json`` (file, paper figure, caption, series, legend),
``table.md`` (every row with its kind and why), ``figures.md`` (captions), ``vfeo_mc.json`` and
``vfeo_events.md``. ``--docs`` regenerates ``docs/bench/reproduction.md`` and ``docs/reproduction.md``'s
generated part.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path

from companion.awpf.train import RECIPES, DdpgConfig, train
from companion.scenario import load_scenario
from companion.usage import setup_logging
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.mission.summary import save_run
from sitl.reproduce import awpf as A
from sitl.reproduce import complexity, overhead
from sitl.reproduce import figures_awpf as FA
from sitl.reproduce import figures_mission as FM
from sitl.reproduce import figures_sensing as FS
from sitl.reproduce import table as T
from sitl.reproduce.page import write_reproduction_page
from sitl.reproduce.runs import SENSE, VAVOID, avoidance_monte_carlo, default_jobs, mission_set, run_all, vfeo_monte_carlo

DEFAULT_OUT = Path("out") / "reproduce"
log = logging.getLogger("skyweave.reproduce")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="skyweave reproduce", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper", help="avoidance scenario (default: paper)")
    ap.add_argument("--sensing-scenario", default="paper_vfeo", help="VFEO sensing scenario ('' to skip)")
    ap.add_argument("--vfeo-avoid-scenario", default="paper_vfeo_avoid", help="VFEO-during-avoidance scenario ('' to skip)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default out/reproduce)")
    ap.add_argument("--actor", default="", help="fly this actor file instead of the shipped policy")
    ap.add_argument("--deadbeat", action="store_true", help="fly the analytic deadbeat follower (no policy)")
    ap.add_argument("--retrain", action="store_true",
                    help="train AWPF and the three references (200 episodes each, seed 0, 2 at a time) into OUT/awpf_runs, "
                         "ship their logs (and the references' actors) to companion/awpf/policies/training, "
                         "check AWPF against the shipped policy and compare them")
    ap.add_argument("--awpf-runs", "--awpf-dir", default="", help="folder of trained <variant>_paper_s0/actor.pt references to compare "
                                                                        "(default: the shipped ones, companion/awpf/policies/training)")
    ap.add_argument("--seeds", type=int, default=20, help="seeds of the VFEO FF-vs-VF Monte Carlo (>= 20 for the table)")
    ap.add_argument("--avoid-seeds", type=int, default=10, help="seeds of the avoidance Monte Carlo")
    ap.add_argument("--awpf-seeds", type=int, default=10, help="evaluation paths of the AWPF comparison")
    ap.add_argument("--radar-mc", action="store_true", help="also run the VFEO Monte Carlo with the radar-equation SNR")
    ap.add_argument("--sizes", default="5,10,15,20,30,40,50", help="formation sizes of the cost measurement ('' to skip)")
    ap.add_argument("--jobs", type=int, default=0, help="worker processes (0: the CPUs, at most 4)")
    ap.add_argument("--no-progress", action="store_true")
    add_docs_flag(ap)
    return ap


def _train_one(job) -> str:
    v, out_dir = job
    kw = dict(RECIPES["residual"]["paper"])
    train(DdpgConfig(variant=v, dynamics="paper", seed=0, episodes=200, out_dir=out_dir, progress=False, **kw))
    return v


def _retrain(run_root: Path, jobs: int) -> None:
    """Train AWPF and the three references (the shipped recipe, seed 0, 200 episodes), ``jobs`` at a
    time (each run is single-threaded and seeded, so the result does not depend on ``jobs``), ship
    their logs and the references' actors, and say whether the AWPF run reproduced the shipped policy."""
    work = [(v, str(run_root / f"{v}_paper_s0")) for v in ("awpf", *A.REFERENCES)]
    with ProcessPoolExecutor(max_workers=max(1, min(jobs, 2)), mp_context=mp.get_context("spawn")) as ex:
        for v in ex.map(_train_one, work):
            log.info("trained %s (200 episodes) -> %s", v, run_root / f"{v}_paper_s0")
    A.ship_training_logs(run_root)
    chk = A.compare_to_shipped(run_root / "awpf_paper_s0" / "actor.pt")
    log.info("retrained AWPF vs the shipped policy: weights %s (max |diff| %.3g), file SHA-256 %s, metadata "
             "differences %s", "identical" if chk["weights_equal"] else "DIFFERENT", chk["max_abs_diff"],
             "equal" if chk["file_sha256_equal"] else "differs", chk["meta_diff"] or "none (wall_s aside)")


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    setup_logging()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = a.jobs or default_jobs()
    prog = not a.no_progress
    t0, c0 = time.perf_counter(), time.process_time()
    scn = load_scenario(a.scenario)
    sens = load_scenario(a.sensing_scenario) if a.sensing_scenario else None
    vav = load_scenario(a.vfeo_avoid_scenario) if a.vfeo_avoid_scenario else None
    run_root = Path(a.awpf_runs) if a.awpf_runs else None
    if a.retrain:
        run_root = out / "awpf_runs"
        _retrain(run_root, jobs)
    fol = scn.follower
    if a.deadbeat:
        fol = replace(fol, kind="deadbeat")
    elif a.actor:
        fol = replace(fol, actor_file=a.actor)
    scn = scn.replace(follower=fol)
    sens = sens.replace(follower=fol) if sens is not None else None
    vav = vav.replace(follower=fol) if vav is not None else None
    runs = run_all(mission_set(scn, sens, vav), jobs, progress=prog)
    for k, r in runs.items():
        save_run(r, out / f"mission_{k}")
    mcs = {}
    if sens is not None and a.seeds > 0:
        mcs["20 dB"] = vfeo_monte_carlo(sens, range(a.seeds), jobs, progress=prog)
        if a.radar_mc:
            mcs["radar SNR"] = vfeo_monte_carlo(sens, range(a.seeds), jobs, snr="radar", progress=prog)
    amc = avoidance_monte_carlo(scn, range(a.avoid_seeds), jobs, progress=prog) if a.avoid_seeds > 0 else {}
    vamc = (avoidance_monte_carlo(vav, range(a.avoid_seeds), jobs, with_ff=True, progress=prog)
            if vav is not None and a.avoid_seeds > 0 else {})
    if prog:
        log.info("AWPF comparison: %d policies x %d evaluation seeds (%.0f s so far)", 5, a.awpf_seeds, time.perf_counter() - t0)
    cmp_ = A.compare_policies(A.shipped_policy_set(run_root), range(a.awpf_seeds), jobs=jobs) if a.awpf_seeds > 0 else None
    logs = A.load_training_logs()
    sizes = tuple(int(x) for x in a.sizes.split(",") if x.strip())
    if prog and len(sizes) >= 3:
        log.info("cost against P = %s (%.0f s so far)", a.sizes, time.perf_counter() - t0)
    curves = complexity.measure(sizes) if len(sizes) >= 3 else []
    ovh = {m: overhead.overhead_rows(sizes or (5, 10, 20, 50), m) for m in overhead.MODELS}
    vf, na = runs["VF"], runs["no-avoid"]
    infos = [FM.fig06(vf, out), FM.fig07(vf, out), FM.figv(vf, out), *FA.fig08_09(logs, out)]
    if sens is not None:
        sv, sf = runs[SENSE + "VF"], runs[SENSE + "FF"]
        infos += [*FS.fig10_18(sv, sf, out), FS.fig11(runs, sv, sf, out, SENSE), FS.fig13(sv, sf, out)]
        if mcs.get("20 dB") is not None and mcs["20 dB"].events:
            infos.append(FS.fig11_mc(mcs["20 dB"], out))
    infos += [FM.fig14(vf, na, out),
              FM.fig_error(vf, out, "fig15_error_chasing.png", "15", slice(0, 21), "Fig. 15: following error, chasing phase",
                           "e_d per UAV 0-20 s, avoidance of s2 shaded"),
              FM.fig16(vf, na, out),
              FM.fig_error(vf, out, "fig17_error_following.png", "17", slice(250, 351),
                           "Fig. 17: following error, following phase (paper.toml)",
                           "e_d per UAV 250-350 s, avoidance of s1 shaded, VFEO cycles marked: none in paper.toml "
                           "(s1 appears 27 m away, eps_P << zeta), so no 276 / 278 s spikes; see fig17_vfeo_avoid")]
    if vav is not None:
        av = runs[VAVOID + "VF"]
        infos += [FM.fig_error(av, out, "fig17_vfeo_avoid.png", "17 (VFEO)", slice(250, 351),
                               "Fig. 17 with VFEO acting during the avoidance (paper_vfeo_avoid, -10 dB echo)",
                               "e_d per UAV 250-350 s with VFEO cycles marked (the spikes of the paper's Fig. 17) "
                               "during the s1 avoidance"),
                  FM.fig16(av, runs[VAVOID + "no-avoid"], out, " with VFEO (paper_vfeo_avoid)",
                           "fig16_vfeo_avoid.png", "16 (VFEO)")]
    md = T.render(T.awpf_rows(cmp_, logs) + T.vfeo_rows(runs, mcs) + T.avoidance_rows(runs, amc, vamc)
                  + T.cost_rows(curves, ovh))
    figs_md = T.figure_table(infos)
    stats_md = T.statistics_md(cmp_, mcs)
    (out / "stats.md").write_text(stats_md + "\n")
    (out / "table.md").write_text(md + "\n")
    (out / "figures.md").write_text(figs_md + "\n")
    (out / "figures.json").write_text(json.dumps([f.as_dict() for f in infos], indent=1) + "\n")
    (out / "vfeo_mc.json").write_text(json.dumps({k: asdict(v) for k, v in mcs.items()}, indent=1) + "\n")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    note = (f"{len(runs)} single missions, VFEO Monte Carlo {a.seeds} seeds, avoidance Monte Carlo {a.avoid_seeds} seeds, "
            f"AWPF comparison {a.awpf_seeds} seeds, {jobs} worker processes: {wall:.0f} s wall "
            f"(this process's CPU {cpu:.0f} s; workers not counted)")
    print(md)
    print("\n" + stats_md)
    print("\n" + figs_md)
    print(f"\n{note} -> {out}")
    if a.docs:
        cmd = command_line("scripts/skyweave reproduce", argv)
        write_bench_page(bench_page_path("reproduction"), "Paper reproduction: paper vs ours", cmd,
                         md + "\n\nStatistics:\n\n" + stats_md + "\n\nFigures:\n\n" + figs_md, plots=[f.path for f in infos], notes=note)
        write_reproduction_page(out, md, infos, cmd, note, curves, ovh, stats_md=stats_md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
