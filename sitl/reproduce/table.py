"""The paper-versus-ours table: every row states its kind (:data:`KINDS`) and one line of why.

Rows that compare an instant use the instants where the compared mechanism acted (the VFEO cycles of
the record), and every stochastic row is a Monte Carlo statistic with its 95 % interval
(:mod:`sitl.reproduce.stats`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.mission import metrics as M
from sitl.reproduce import stats
from sitl.reproduce.awpf import LABEL, PAPER_CONVERGENCE, PAPER_ERROR_M, convergence_episode
from sitl.reproduce.figures_sensing import event_cycles
from sitl.reproduce.runs import SENSE

REPRODUCED = "reproduced"
BY_CONSTRUCTION = "by construction (scenario fitted)"
NOT_REPRODUCED = "not reproduced"
NOT_COMPARABLE = "not comparable"
CORRECTED = "corrected (paper error)"
#: The five row kinds.
KINDS = (REPRODUCED, BY_CONSTRUCTION, NOT_REPRODUCED, NOT_COMPARABLE, CORRECTED)


@dataclass(frozen=True)
class Row:
    quantity: str
    paper: str
    ours: str
    kind: str
    why: str

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"row {self.quantity!r}: kind {self.kind!r} is not one of {KINDS}")


def _ci(x, d=2, unit="m") -> str:
    return stats.mean_ci(x).fmt(d, unit)


def awpf_rows(cmp_, logs: dict) -> list[Row]:
    """Section VI-A AWPF rows: the paired evaluation and the shipped training logs."""
    rows = []
    if cmp_ is None or "awpf" not in cmp_.errors_m:
        return [Row("AWPF following error", "1.7 m", "not run", NOT_REPRODUCED, "--awpf-seeds 0")]
    a = cmp_.errors_m["awpf"]
    n = len(cmp_.seeds)
    rows.append(Row(f"AWPF following error, {n} seeded paths x 5 UAVs, {cmp_.duration_s:.0f} s", "1.7 m",
                    _ci(a, 3), REPRODUCED if stats.mean_ci(a).hi < 1.7 else NOT_REPRODUCED,
                    "mean e_d over the following phase (e_d < 3 m) of the shipped paper policy; a seed = one seeded random "
                    "leader path (evaluation seed; the policies are fixed, trained with seed 0); paper: < 1.7 m"))
    for v in ("fwpf-d", "fwpf-dv", "fwpf-d-f"):
        pe = PAPER_ERROR_M[v]
        if v not in cmp_.errors_m:
            rows.append(Row(f"{LABEL[v]} vs AWPF following error (paired)", f"{pe} m vs 1.7 m" if np.isfinite(pe) else "worst",
                            "no trained policy", NOT_REPRODUCED,
                            "no reference actor under companion/awpf/policies/training (or --awpf-runs); "
                            "`--retrain` trains them (200 episodes each, ~6 min idle each, 2 at a time)"))
            continue
        pr = cmp_.paired[v]
        better = pr.mean_diff.lo > 0
        rows.append(Row(f"{LABEL[v]} - AWPF following error (paired, {pr.n} seeds)",
                        f"{pe - 1.7:+.1f} m" if np.isfinite(pe) else "> 0 (worst)", pr.fmt(),
                        REPRODUCED if better and pr.p_wilcoxon < 0.05 else NOT_REPRODUCED,
                        f"{LABEL[v]} {_ci(cmp_.errors_m[v], 3)}; paired over evaluation paths, one training seed "
                        "(0) per variant: the spread over training seeds is not covered (issue 15)"))
    if "reach" in cmp_.paired:
        pr = cmp_.paired["reach"]
        rows.append(Row(f"reach law (no DDPG) - AWPF following error (paired, {pr.n} seeds)", "-", pr.fmt(),
                        NOT_COMPARABLE, "not in the paper: the residual actor's base law alone, i.e. what DDPG adds "
                                        f"(reach law {_ci(cmp_.errors_m['reach'], 4)})"))
    for v in ("awpf", "fwpf-d", "fwpf-dv", "fwpf-d-f"):
        d = logs.get(v)
        pc = PAPER_CONVERGENCE[v]
        paper = f"{pc:.0f}" if np.isfinite(pc) else "slowest"
        if d is None:
            rows.append(Row(f"{LABEL[v]} episodes to convergence", paper, "no training log", NOT_REPRODUCED,
                            "the shipped policies' training logs were not kept; `--retrain` regenerates them"))
            continue
        n = int(d["log"]["episode"].size)
        c = convergence_episode(d)
        rows.append(Row(f"{LABEL[v]} episodes to convergence (evaluation return)", paper,
                        f"{c:.0f}" if np.isfinite(c) else f"n/a ({n} episodes logged)",
                        NOT_REPRODUCED if (n < 200 or not np.isfinite(c)) else
                        (REPRODUCED if abs(c - pc) <= 0.25 * pc else NOT_REPRODUCED),
                        f"{d['run']}: {n} of 200 episodes logged" + ("" if n >= 200 else " (retraining cut short by the deadline)")))
    return rows


def vfeo_rows(runs: dict, mcs: dict) -> list[Row]:
    """Section VI-B rows: VFEO events of the sensing scenario and the paired Monte Carlo."""
    rows = []
    vf, ff = runs.get(SENSE + "VF"), runs.get(SENSE + "FF")
    if vf is not None:
        ev = event_cycles(vf)
        t = vf["time_s"]
        rows.append(Row("VFEO cycles (eps_P(k+1) > zeta, VFEO ran), sensing scenario", "275, 277 s",
                        ", ".join(f"{t[k]:.0f}" for k in ev) + " s" if ev.size else "none", NOT_COMPARABLE,
                        "the leader path is not given by the paper; ours first sees s1 188 m away, where eps_P > zeta"))
        e_ff, e_vf = M.obstacle_errors(ff)[ev[:2] + 1, 1], M.obstacle_errors(vf)[ev[:2] + 1, 1]
        rows.append(Row("FF / VF error at the fixes after the first two VFEO cycles (seed 0, 20 dB)",
                        "FF 2.05 / 0.78 m, VF 0.02 / 0.03 m",
                        "FF " + " / ".join(f"{x:.2f}" for x in e_ff) + " m, VF " + " / ".join(f"{x:.2f}" for x in e_vf) + " m",
                        NOT_COMPARABLE, "one seed is one noise draw: the Monte Carlo rows below are the comparison"))
        pl_v, pl_f = runs.get(SENSE + "VF-planar"), runs.get(SENSE + "FF-planar")
        if pl_v is not None and pl_f is not None:
            evp = event_cycles(pl_v)
            e = M.obstacle_errors(pl_f)[270:291, 1]
            rows.append(Row("planar formation (eq. 12 literally): FF error of s1, 270-290 s, median", "-",
                            f"{np.nanmedian(e):.2f} m (VFEO cycles: {evp.size})", CORRECTED,
                            "a coplanar formation cannot tell s1 from its mirror image in the formation plane "
                            "(same ranges and rates); ours flies +-1.5 m VFT altitude offsets"))
    for snr, mc in mcs.items():
        n = len(mc.seeds)
        if not mc.events:
            rows.append(Row(f"VFEO Monte Carlo ({snr}, {n} seeds)", "-", "no VFEO event", NOT_REPRODUCED, "no event"))
            continue
        vfe, ffe = np.array(mc.vf_err_m), np.array(mc.ff_err_m)
        pr = stats.paired_test(ffe, vfe)
        mv, mf = stats.median_ci(vfe), stats.median_ci(ffe)
        rat = mf.value / mv.value if mv.value > 0 else float("nan")
        sig = pr.p_sign < 0.05 and pr.wins_b > pr.n / 2
        rows.append(Row(f"error at the fix after VFEO, FF vs VF, {snr}: median, {mc.events} events / {n} seeds",
                        "FF 2.05 / 0.78 -> VF 0.02 / 0.03 m (VF better)",
                        f"FF {mf.fmt(2, 'm')}, VF {mv.fmt(2, 'm')}; VF better in {pr.wins_b}/{pr.n}, "
                        f"sign p = {pr.p_sign:.2g}, Wilcoxon p = {pr.p_wilcoxon:.2g}",
                        REPRODUCED if sig else NOT_REPRODUCED,
                        "direction of the effect (paired by seed and event; a seed = the scenario seed, i.e. the echo / "
                        "detection noise stream of the mission; same stream until VFEO moves the UAVs)"))
        rows.append(Row(f"size of the VFEO effect, {snr}: median FF / median VF", "25x to 100x", f"{rat:.2f}x",
                        NOT_REPRODUCED, "see the next row: a 0.02 m fix at eps_P ~ zeta is not an expected outcome"))
        k = int(np.sum(vfe < mc.zeta_m))
        pb = np.array(mc.p_below)
        rows.append(Row(f"P(VF error < zeta at the fix after VFEO), {snr}", "always (every event)",
                        f"{stats.proportion_ci(k, vfe.size).fmt(2)}; CRLB-expected {np.nanmean(pb):.2f}; "
                        f"FF {stats.proportion_ci(int(np.sum(ffe < mc.zeta_m)), ffe.size).fmt(2)}", CORRECTED,
                        "eps_P = sqrt(tr CRLB) bounds the RMS error, not each draw: at eps_P = zeta an efficient fix is "
                        "within zeta with P(chi2_3 < 3) = 61 %; the observed rate matches the CRLB-expected one"))
        pw = stats.paired_test(mc.ff_rms_m, mc.vf_rms_m)
        rows.append(Row(f"RMS error of s1, 260-300 s, {snr}, FF vs VF ({n} seeds, paired)", "-",
                        f"FF {_ci(mc.ff_rms_m, 3)}, VF {_ci(mc.vf_rms_m, 3)}; Wilcoxon p = {pw.p_wilcoxon:.2g}",
                        NOT_COMPARABLE, "the paper reports single instants only"))
        ne = np.array(mc.nees)
        rows.append(Row(f"NEES e'C^-1 e of the VF fixes, {snr}", "-", f"{_ci(ne, 2, '')}; chi2_3 mean 3",
                        NOT_COMPARABLE, "consistency of the CRLB as the fix covariance (not in the paper)"))
    return rows


def avoidance_rows(runs: dict, amc: dict, vamc: dict) -> list[Row]:
    """Section VI-C rows (single runs for what is deterministic, Monte Carlo for the rest)."""
    rows = []
    vf, na = runs["VF"], runs["no-avoid"]
    S, Sna = M.summarize(vf), M.summarize(na)
    mc = amc.get("VF")
    n = len(mc.seeds) if mc else 0
    ce = mc.chase_end_s if mc else [S.following_start_s]
    rows.append(Row(f"chasing -> following (all e_d < 3 m), {n} seeds", "9-10 s", _ci(ce, 1, "s"), NOT_REPRODUCED,
                    "the shipped actor is a residual on the reach law and chases at up to 78 m/s"))
    fe = mc.following_error_m if mc else [S.following_error_mean_m]
    rows.append(Row(f"mission following error (following phase, outside avoidance/VFEO), {n} seeds", "< 1.7 m",
                    _ci(fe, 3), REPRODUCED if stats.mean_ci(fe).hi < 1.7 else NOT_REPRODUCED, "5 UAVs, 400 s"))
    ft = mc.first_trigger_s if mc else []
    rows.append(Row(f"avoidance trigger in the chase (s2), {n} seeds", "2 s", _ci(ft, 1, "s"), BY_CONSTRUCTION,
                    f"paper.toml's first leader leg was fitted to send the chase across s2's track "
                    f"(without avoidance s2 passes {Sna.min_obstacle_distance_m[0].min():.2f} m from a UAV)"))
    ch_end = [x.end_s for x in S.episodes if x.start_s < 50]
    rows.append(Row("return to path following after s2 (seed 0)", "16 s", f"{ch_end[0]:.0f} s" if ch_end else "no avoidance",
                    NOT_REPRODUCED, "s2 exists only during 1-6 s (the paper's own data): a 15 s avoidance cannot follow"))
    fs, fe_ = (mc.follow_start_s, mc.follow_end_s) if mc else ([], [])
    rows.append(Row(f"avoidance of s1 in the following phase, start / end, {n} seeds", "281 / 330 s",
                    f"{_ci(fs, 1, 's')} / {_ci(fe_, 1, 's')}", BY_CONSTRUCTION,
                    "the leader's end state was fitted so that u_3's VFT is within r_s of s1 from 281 to 329 s"))
    mx = mc.max_error_avoid_m if mc else []
    rows.append(Row(f"max following error during the s1 avoidance, {n} seeds", "2.92 m", _ci(mx, 2), BY_CONSTRUCTION,
                    "set by the VFT's fitted miss distance m (deviation ~ r_s - m)"))
    foll = [x for x in S.episodes if x.start_s >= 50]
    rec_s = foll[-1].recovered_s if foll else float("nan")
    rows.append(Row("back to the pre-avoidance error after the s1 avoidance (seed 0)", "<= 15 s",
                    "never" if not np.isfinite(rec_s) else f"{rec_s:.0f} s",
                    REPRODUCED if np.isfinite(rec_s) and rec_s <= 15 else NOT_REPRODUCED,
                    "the N-HSF projection leaves path following intact after avoidance (no conflict of subtasks)"))
    col = mc.collision if mc else [S.collision]
    dm = np.array(mc.min_dist_m) if mc else S.min_obstacle_distance_m.min(axis=1)[None]
    rows.append(Row(f"collisions, {n} seeds", "none", f"{int(np.sum(col))} of {len(col)} "
                    f"(95 % upper bound {stats.proportion_ci(int(np.sum(col)), len(col)).hi:.2f})",
                    REPRODUCED if not np.any(col) else NOT_REPRODUCED,
                    f"min distance s2 {dm[:, 0].min():.2f} m, s1 {dm[:, 1].min():.2f} m over seeds; collision distance "
                    f"{float(S.collision_distance_m.max()):.2f} m, checked between samples"))
    rows.append(Row("min inter-UAV distance, following phase (seed 0)", ">= r_min = 5 m", f"{S.inter_uav_min_m:.2f} m",
                    REPRODUCED if S.inter_uav_min_m >= vf.meta["r_min_m"] else NOT_REPRODUCED, ""))
    ev = [x for x in S.vfeo if x.triggered]
    rows.append(Row("VFEO spikes of the following error during 250-280 s (Fig. 17)", "276, 278 s",
                    f"{len(ev)} VFEO cycles", NOT_REPRODUCED,
                    "s1 appears 27 m from the leader in paper.toml: eps_P(k+1) ~ 0.03 m << zeta, VFEO never acts "
                    "(the scenario that gives VFEO events, paper_vfeo.toml, cannot give the 49 s avoidance)"))
    if vamc:
        v, f = vamc["VF"], vamc.get("FF")
        nv = len(v.seeds)
        rows.append(Row(f"VFEO during the s1 avoidance (paper_vfeo_avoid: -10 dB echo), {nv} seeds", "-",
                        f"VFEO cycles while avoiding {_ci(v.vfeo_during_avoid, 1, '')}; collisions {int(np.sum(v.collision))}",
                        NOT_COMPARABLE, "scenario added here (issue 17): both subtasks act in the same cycles"))
        if f is not None:
            pr = stats.paired_test(f.obstacle_rms_avoid_m, v.obstacle_rms_avoid_m)
            pm = stats.paired_test(f.max_error_avoid_m, v.max_error_avoid_m)
            rows.append(Row(f"FF vs VF during that avoidance: RMS error of s1 / max following error ({nv} seeds, paired)", "-",
                            f"s1 error FF {_ci(f.obstacle_rms_avoid_m, 3)}, VF {_ci(v.obstacle_rms_avoid_m, 3)} "
                            f"(Wilcoxon p = {pr.p_wilcoxon:.2g}); max e_d FF {_ci(f.max_error_avoid_m)}, "
                            f"VF {_ci(v.max_error_avoid_m)} (p = {pm.p_wilcoxon:.2g}); min distance to s1 VF "
                            f"{np.min(np.array(v.min_dist_m)[:, 1]):.2f} m", NOT_COMPARABLE,
                            "what VFEO buys and costs while avoiding (not in the paper)"))
    return rows


def cost_rows(curves, overhead) -> list[Row]:
    """Complexity (eq. 23-24, VFEO) and communication-overhead rows."""
    rows = []
    for c in curves or []:
        b = c.exponent
        ok = np.isfinite(b.value) and b.lo <= c.claimed + 0.25
        rows.append(Row(f"cost exponent of {c.name} in P ({c.sizes[0]}-{c.sizes[-1]})", f"O(P^{c.claimed:.0f})",
                        f"P^{b.value:.2f} [{b.lo:.2f}, {b.hi:.2f}]; {c.time_s[0] * 1e3:.2f} -> {c.time_s[-1] * 1e3:.2f} ms",
                        REPRODUCED if ok else NOT_REPRODUCED,
                        "fit t = c P^b of CPU time per call; the claim is an upper order (Python call overhead "
                        "flattens small P)"))
    for model, rs in (overhead or {}).items():
        r0, r1 = rs[0], rs[-1]
        rows.append(Row(f"ISAC-carried traffic per cycle, {model} model (reports + VFT broadcasts)",
                        "saved 2 C_t (P-1)",
                        f"P={r0.p}: {r0.total_b} B vs 2 C_t (P-1) = {r0.paper_b:.0f} B (C_t {r0.c_t_b:.0f} B); "
                        f"P={r1.p}: {r1.total_b} B vs {r1.paper_b:.0f} B ({r1.ratio:.2f}x)", CORRECTED,
                        "the paper says 'reduced by a factor of 2 C_t (P-1)': it is an amount (bytes per cycle) linear in "
                        "P-1, not a factor; our broadcast VFTs share one header, so the saving is below 2 C_t (P-1)"
                        + ("" if model == "difference" else "; absolute model: same report message (size from the "
                           "message definition, the absolute fusion model is not merged)")))
    return rows


def render(rows: list[Row]) -> str:
    """Markdown table of ``rows``."""
    head = "| Quantity | Paper | Ours | Kind | Why |\n|---|---|---|---|---|"
    esc = [(r.quantity, r.paper, r.ours, r.kind, r.why) for r in rows]
    return head + "\n" + "\n".join("| " + " | ".join(str(x).replace("|", "/") for x in r) + " |" for r in esc)


def figure_table(infos) -> str:
    """Markdown table of the figure captions (paper figure number, file, caption)."""
    lines = ["| Paper fig. | File | Caption |", "|---|---|---|"]
    for f in infos:
        lines.append(f"| {f.paper_fig} | `{f.path.name}` | {f.caption} |")
    return "\n".join(lines)


def statistics_md(cmp_, mcs: dict) -> str:
    """The two paired comparisons as tables: AWPF against each reference (per evaluation path) and
    FF against VF at the VFEO fixes (per event) and over the 260-300 s window (per seed)."""
    lines = []
    if cmp_ is not None and "awpf" in cmp_.errors_m:
        lines += [f"AWPF against the references: following error over {len(cmp_.seeds)} evaluation seeds (a seed = one "
                  f"seeded random leader path, {cmp_.duration_s:.0f} s, 5 UAVs; every policy flies the same paths; "
                  "one training seed, 0, per policy: the spread over training seeds is not covered). Paired "
                  "difference = reference - AWPF (positive: AWPF better).\n",
                  "| policy | mean error [95 % CI] | median [95 % CI] | diff vs AWPF [95 % CI] | AWPF better | "
                  "Wilcoxon p | t p | sign p |", "|---|---|---|---|---|---|---|---|"]
        for lab, e in cmp_.errors_m.items():
            m, md = stats.mean_ci(e), stats.median_ci(e)
            row = f"| {LABEL.get(lab, lab)} | {m.fmt(3, 'm')} | {md.fmt(3, 'm')} |"
            pr = cmp_.paired.get(lab)
            if pr is None:
                row += " - | - | - | - | - |"
            else:
                d = pr.mean_diff
                row += (f" {d.value:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}] m | {pr.wins_b}/{pr.n} | {pr.p_wilcoxon:.2g} | "
                        f"{pr.p_t:.2g} | {pr.p_sign:.2g} |")
            lines.append(row)
        lines.append("")
    for snr, mc in mcs.items():
        if not mc.events:
            continue
        vfe, ffe = np.array(mc.vf_err_m), np.array(mc.ff_err_m)
        pe, pw = stats.paired_test(ffe, vfe), stats.paired_test(mc.ff_rms_m, mc.vf_rms_m)
        lines += [f"VFEO, fixed (FF, VFEO off) against variable formation (VF), {snr}, {len(mc.seeds)} seeds (a seed = "
                  "the scenario seed of paper_vfeo.toml: the mission's echo / detection noise stream; FF and VF of "
                  "a seed share it until VFEO moves the UAVs). Paired difference = FF - VF (positive: VF better).\n",
                  "| sample | n | FF [95 % CI] | VF [95 % CI] | FF - VF [95 % CI] | VF better | Wilcoxon p | t p | sign p |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for nm, a, b, pr, f in (("error at the fix after each VFEO cycle (median)", ffe, vfe, pe, stats.median_ci),
                                ("RMS error of s1, 260-300 s, per seed (mean)", mc.ff_rms_m, mc.vf_rms_m, pw, stats.mean_ci)):
            d = pr.mean_diff
            lines.append(f"| {nm} | {pr.n} | {f(a).fmt(3, 'm')} | {f(b).fmt(3, 'm')} | {d.value:+.3f} [{d.lo:+.3f}, "
                         f"{d.hi:+.3f}] m | {pr.wins_b}/{pr.n} | {pr.p_wilcoxon:.2g} | {pr.p_t:.2g} | {pr.p_sign:.2g} |")
        kf, kv = int(np.sum(ffe < mc.zeta_m)), int(np.sum(vfe < mc.zeta_m))
        lines += [f"| fraction of fixes after VFEO within zeta = {mc.zeta_m:g} m (Wilson) | {vfe.size} | "
                  f"{stats.proportion_ci(kf, ffe.size).fmt(2)} | {stats.proportion_ci(kv, vfe.size).fmt(2)} | - | - | - | - | - |", ""]
    return "\n".join(lines)
