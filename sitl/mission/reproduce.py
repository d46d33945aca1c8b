"""Reproduce the paper's Section VI in one command (``skyweave reproduce`` / ``scripts/reproduce_paper.py``).

Runs, with the shipped AWPF ``paper`` policy (or ``--actor FILE``; ``--retrain`` trains one first
with ``companion.awpf.train``; ``--deadbeat`` the analytic follower):

* the avoidance scenario ``companion/scenarios/paper.toml`` (Section VI-A/C: chase, following,
  avoidance of s2 and s1): variable formation (VF), fixed formation (FF), avoidance off;
* the sensing scenario ``companion/scenarios/paper_vfeo.toml`` (Section VI-B, s1 first seen far
  away): VF / FF at 20 dB and radar-equation SNR, planar formation, the paper's VFEO rule
  ("always"), ``vfeo.confidence = 0.9``; and an FF-vs-VF Monte Carlo over ``--seeds``;

writes the figures matching Fig. 6, 7, v, 10, 11, 13, 14, 15, 16, 17 (Fig. 8 and 9 from the AWPF
helper's training logs when ``--awpf-dir`` holds them), ``table.md`` (paper value, ours,
difference) and ``vfeo_events.md`` (every eps_P(k+1) > zeta cycle with the CRLB-expected
probability of an error below zeta).
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.scenario import FollowerSpec, load_scenario
from companion.usage import setup_logging
from sitl.mission import metrics as M
from sitl.mission.runner import DeadbeatFollower, make_follower, run_mission
from sitl.mission.summary import save_run
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page

DEFAULT_OUT = Path("out") / "reproduce"

log = logging.getLogger("skyweave.reproduce")


def variants(scn) -> dict:
    """name -> scenario of every variant the figures and the table need."""
    ff = replace(scn.vfeo, enabled=False)
    radar = replace(scn.sensing, snr_model="radar")
    planar = tuple(0.0 for _ in scn.uavs)
    return {"VF": scn, "FF": scn.replace(vfeo=ff),
            "no-avoid": scn.replace(avoidance=replace(scn.avoidance, enabled=False), vfeo=ff),
            "VF-radar": scn.replace(sensing=radar), "VF-always": scn.replace(vfeo=replace(scn.vfeo, gating="always")), "FF-radar": scn.replace(sensing=radar, vfeo=ff),
            "VF-planar": scn.replace(altitude_offsets_m=planar),
            "VF-conf90": scn.replace(vfeo=replace(scn.vfeo, confidence=0.9)),
            "FF-planar": scn.replace(altitude_offsets_m=planar, vfeo=ff)}


#: Variants of the avoidance scenario (paper.toml) the table and figures need.
AVOID_VARIANTS = ("VF", "FF", "no-avoid")
#: Prefix of the runs of the sensing (VFEO) scenario (paper_vfeo.toml).
SENSE = "S-"


def _runs(scn, follower, progress: bool = True, sensing_scn=None):
    """name -> record: :data:`AVOID_VARIANTS` of ``scn`` and every :func:`variants` of ``sensing_scn``
    (prefixed :data:`SENSE`)."""
    items = [(k, v) for k, v in variants(scn).items() if k in AVOID_VARIANTS]
    if sensing_scn is not None:
        items += [(SENSE + k, v) for k, v in variants(sensing_scn).items()]
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc="missions", unit="mission")
    return {k: run_mission(v, follower=follower) for k, v in items}


def monte_carlo(scn, follower, seeds, window=(270, 286), obstacle: int = 1, progress: bool = True) -> dict:
    """FF vs VF obstacle-error statistics over ``seeds`` (20 dB and radar SNR): for each variant, the
    per-seed errors ``[S, W]`` on the samples of ``window`` and, at the samples right after a VFEO
    event of the VF run, the paired FF / VF errors."""
    ff = replace(scn.vfeo, enabled=False)
    radar = replace(scn.sensing, snr_model="radar")
    out = {}
    jobs = [(snr, seed) for snr in ("20 dB", "radar") for seed in seeds]
    if progress:
        from tqdm import tqdm
        jobs = tqdm(jobs, desc="monte carlo", unit="pair")
    for snr, seed in jobs:
        base = scn.replace(seed=int(seed), sensing=radar if snr == "radar" else scn.sensing)
        vf = run_mission(base, follower=follower)
        fx = run_mission(base.replace(vfeo=ff), follower=follower)
        ev = np.flatnonzero(vf["vfeo_triggered"][:-1] & (vf["time_s"][:-1] >= window[0] - 1))
        d = out.setdefault(snr, {"vf_event": [], "ff_event": [], "vf_win": [], "ff_win": [], "events": 0,
                                 "p_below": [], "nees": []})
        for x in M.vfeo_events(vf):
            if x.triggered and np.isfinite(x.p_below_zeta):
                d["p_below"].append(x.p_below_zeta)
        d["nees"] += list(M.nees(vf, obstacle, window))
        ev_err_vf = M.obstacle_errors(vf)[ev + 1, obstacle]
        ev_err_ff = M.obstacle_errors(fx)[ev + 1, obstacle]
        d["vf_event"] += list(ev_err_vf)
        d["ff_event"] += list(ev_err_ff)
        d["events"] += int(ev.size)
        sl = slice(*window)
        d["vf_win"].append(M.obstacle_errors(vf)[sl, obstacle])
        d["ff_win"].append(M.obstacle_errors(fx)[sl, obstacle])
    return out


def _err_at(rec, t_s: float, obstacle: int = 1) -> float:
    k = int(round(t_s / rec.meta["dt_s"]))
    return float(M.obstacle_errors(rec)[k, obstacle])


def _event_rows(runs, names_labels) -> list[tuple]:
    """VFEO event rows: observed fraction below zeta vs the fraction the CRLB predicts."""
    rows = []
    for nm, lab in names_labels:
        if nm not in runs:
            continue
        rec = runs[nm]
        z = rec.meta["zeta_m"]
        evs = [x for x in M.vfeo_events(rec) if x.triggered]
        okn = sum(x.below_zeta for x in evs)
        opt = sum(np.isfinite(x.vfeo_eps_p_m) and x.vfeo_eps_p_m <= z for x in evs)
        pexp = float(np.nansum([x.p_below_zeta for x in evs]))
        rows.append((f"VFEO events, {lab} -> actual error < zeta at k+1", "every event",
                     f"{len(evs)} events, {okn} below zeta",
                     f"CRLB-expected {pexp:.1f} of {len(evs)}; VFEO's own optimum <= zeta in {opt}; "
                     + ", ".join(f"{x.time_s:.0f}s:{x.actual_error_next_m:.2f}m(p={x.p_below_zeta:.2f})"
                                 for x in evs[:4])))
    return rows


def table(runs, follower_name: str, awpf_rows=(), mc=None, n_seeds: int = 0) -> str:
    """The markdown table. ``runs``: :func:`_runs` (avoidance variants of paper.toml and the
    :data:`SENSE`-prefixed variants of the sensing scenario)."""
    vf, na = runs["VF"], runs["no-avoid"]
    sv = runs.get(SENSE + "VF", vf)
    sf = runs.get(SENSE + "FF", runs["FF"])
    S = M.summarize(vf)
    Sna = M.summarize(na)
    rows = [("Quantity", "Paper", "Ours", "Difference / note")]
    rows += list(awpf_rows)
    k0 = M.following_phase_start(vf)
    t_follow = float(vf["time_s"][k0]) if k0 is not None else float("nan")
    rows.append(("chasing -> following (all e_d < 3 m)", "10 s", f"{t_follow:.0f} s", f"{t_follow - 10:+.0f} s"))
    rows.append(("mission following error (mean, following phase, no avoid/VFEO)", "< 1.7 m",
                 f"{S.following_error_mean_m:.3f} m", f"{S.following_error_mean_m - 1.7:+.3f} m ({follower_name})"))
    tag = f" ({sv.meta['scenario']})" if sv is not vf else ""
    for t in (276.0, 278.0):
        pf = {276.0: 2.05, 278.0: 0.78}[t]
        pv = {276.0: 0.02, 278.0: 0.03}[t]
        rows.append((f"FF obstacle error at {t:.0f} s (20 dB){tag}", f"{pf} m", f"{_err_at(sf, t):.3f} m",
                     f"{_err_at(sf, t) - pf:+.3f} m"))
        rows.append((f"VF obstacle error at {t:.0f} s (20 dB){tag}", f"{pv} m", f"{_err_at(sv, t):.3f} m",
                     f"{_err_at(sv, t) - pv:+.3f} m"))
        if SENSE + "FF-radar" in runs:
            rows.append((f"FF / VF obstacle error at {t:.0f} s (radar SNR){tag}", "-",
                         f"{_err_at(runs[SENSE + 'FF-radar'], t):.3f} / {_err_at(runs[SENSE + 'VF-radar'], t):.3f} m",
                         "radar-equation SNR"))
            rows.append((f"FF / VF obstacle error at {t:.0f} s (planar formation, eq. 12){tag}", f"{pf} / {pv} m",
                         f"{_err_at(runs[SENSE + 'FF-planar'], t):.3f} / {_err_at(runs[SENSE + 'VF-planar'], t):.3f} m",
                         "mirror image of s1 in the formation plane"))
    rows.append(("FF / VF obstacle error at 276 / 278 s in the avoidance scenario (20 dB)", "-",
                 f"{_err_at(runs['FF'], 276.0):.3f} / {_err_at(vf, 276.0):.3f}, "
                 f"{_err_at(runs['FF'], 278.0):.3f} / {_err_at(vf, 278.0):.3f} m",
                 "s1 appears 27 m from the leader there: no eps_P > zeta"))
    for snr, d in (mc or {}).items():
        if d["events"]:
            vfe, ffe = np.array(d["vf_event"]), np.array(d["ff_event"])
            pb = np.array(d["p_below"])
            rows.append((f"obstacle error after VFEO events, {n_seeds} seeds, {snr}: FF / VF median{tag}",
                         "FF 2.05/0.78 -> VF 0.02/0.03 m", f"{np.nanmedian(ffe):.3f} / {np.nanmedian(vfe):.3f} m",
                         f"{d['events']} events; VF < zeta in {np.mean(vfe < 0.5) * 100:.0f} % (CRLB-expected "
                         f"{np.mean(pb) * 100 if pb.size else float('nan'):.0f} %), FF < zeta in "
                         f"{np.mean(ffe < 0.5) * 100:.0f} %"))
        fw, vw = np.array(d["ff_win"]), np.array(d["vf_win"])
        ne = np.array(d["nees"])
        rows.append((f"obstacle error 270-285 s, {n_seeds} seeds, {snr}: FF / VF RMS{tag}", "-",
                     f"{np.sqrt(np.nanmean(fw**2)):.3f} / {np.sqrt(np.nanmean(vw**2)):.3f} m",
                     f"VF NEES e'C^-1 e mean {np.mean(ne) if ne.size else float('nan'):.2f} over {ne.size} fixes "
                     "(3 if the CRLB is the error covariance)"))
    ep = list(S.episodes)
    chase = [x for x in ep if x.start_s < 50]
    foll = [x for x in ep if x.start_s >= 250]
    d_na = Sna.min_obstacle_distance_m
    if chase:
        c = chase[0]
        rows.append(("avoidance trigger (chasing, s2)", "2 s", f"{c.start_s:.0f} s",
                     f"{c.start_s - 2:+.0f} s; without avoidance s2 passes {d_na[0].min():.2f} m from a UAV "
                     f"(r_s {vf.meta['r_s_m']:.0f} m)"))
        rows.append(("return to path following (chasing)", "16 s", f"{c.end_s:.0f} s",
                     f"{c.end_s - 16:+.0f} s; s2 exists 1-6 s only; avoidance active {c.start_s:.0f}-{c.end_s:.0f} s"))
    else:
        rows.append(("avoidance trigger (chasing, s2)", "2 s", "not triggered",
                     f"s2 never within the (predictive) r_s: min distance {S.min_obstacle_distance_m[0].min():.1f} m"))
    if foll:
        f0, f1 = foll[0], foll[-1]
        mx = max(x.max_error_m for x in foll)
        rows.append(("avoidance during (following, s1)", "281-330 s", f"{f0.start_s:.0f}-{f1.end_s:.0f} s",
                     f"{f0.start_s - 281:+.0f} / {f1.end_s - 330:+.0f} s"))
        rows.append(("max following error during avoidance", "2.92 m", f"{mx:.2f} m", f"{mx - 2.92:+.2f} m"))
        rec_s = f1.recovered_s
        rows.append(("back to pre-avoidance error after avoidance", "<= 15 s (331-350 s)",
                     "never" if not np.isfinite(rec_s) else f"{rec_s:.0f} s", f"pre level {f1.pre_level_m:.2f} m"))
    else:
        rows.append(("avoidance during (following, s1)", "281-330 s", "not triggered", ""))
    dmin = S.min_obstacle_distance_m
    cd = S.collision_distance_m
    rows.append(("collision", "none", "none" if not S.collision else "COLLISION",
                 f"min distance s2 {dmin[0].min():.2f} m, s1 {dmin[1].min():.2f} m (collision distance "
                 f"{cd.max():.4f} m, checked between samples)"))
    rows.append(("min distance without avoidance (s2 / s1)", "-", f"{d_na[0].min():.2f} / {d_na[1].min():.2f} m",
                 "COLLISION" if Sna.collision else f"inside r_s = {vf.meta['r_s_m']:.0f} m, above the collision distance"))
    rows.append(("min inter-UAV distance, following phase", ">= 5 m", f"{S.inter_uav_min_m:.2f} m", ""))
    ev = [x for x in S.vfeo if x.triggered]
    ok = sum(x.below_zeta for x in ev)
    rows.append(("VFEO events, avoidance scenario (eps_P(k+1) > zeta) -> error < zeta at k+1", "276, 278 s",
                 f"{len(ev)} events, {ok} below zeta", ", ".join(f"{x.time_s:.0f}s:{x.actual_error_next_m:.2f}m"
                                                                 for x in ev[:8])))
    rows += _event_rows(runs, ((SENSE + "VF", f"20 dB{tag}"), (SENSE + "VF-radar", f"radar SNR{tag}"),
                               (SENSE + "VF-always", f"20 dB, gating 'always' (the paper's rule){tag}"),
                               (SENSE + "VF-conf90", f"20 dB, vfeo.confidence 0.9{tag}")))
    rows.append(("mission wall time (one process)", "-", f"{vf.wall_s:.1f} s", "<= 30 s required"))
    w = [max(len(str(r[i])) for r in rows) for i in range(4)]
    out = ["| " + " | ".join(str(r[i]).ljust(w[i]) for i in range(4)) + " |" for r in rows]
    out.insert(1, "|" + "|".join("-" * (w[i] + 2) for i in range(4)) + "|")
    return "\n".join(out)


def figures(runs, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    vf, ff, na = runs["VF"], runs["FF"], runs["no-avoid"]
    t = vf["time_s"]

    def save(fig, name):
        p = out / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)

    # Fig. 6: trajectories
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    u = vf["uav_pos_enu_m"]
    for i in range(u.shape[1]):
        ax.plot(u[:, i, 0], u[:, i, 1], u[:, i, 2], lw=1, label=f"u{vf.meta['uav_ids'][i]}")
    lp = vf["leader_pos_enu_m"]
    ax.plot(lp[:, 0], lp[:, 1], lp[:, 2], "k--", lw=1, label="virtual leader")
    ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.set_zlabel("z (m)"); ax.legend(fontsize=7)
    ax.set_title("Fig. 6: path following (AWPF + N-HSF)")
    save(fig, "fig06_trajectories.png")
    # Fig. 7 and v
    e = M.following_error(vf)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t, e, lw=0.8); ax.set_yscale("log"); ax.set_xlabel("t (s)"); ax.set_ylabel("e_d (m)")
    ax.set_title("Fig. 7: following error (eq. 13, nominal VFTs)")
    save(fig, "fig07_following_error.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t, np.linalg.norm(vf["uav_vel_enu_mps"], axis=2).mean(axis=1), label="formation mean speed")
    ax.plot(t, np.linalg.norm(vf["leader_vel_enu_mps"], axis=1), "k--", label="leader")
    ax.set_xlim(0, 60); ax.set_xlabel("t (s)"); ax.set_ylabel("speed (m/s)"); ax.legend()
    ax.set_title("Fig. v: formation velocity")
    save(fig, "fig_v_velocity.png")
    # Fig. 10 / 11 / 13: VF vs FF obstacle estimation (the sensing scenario when it was flown)
    av_vf = vf
    vf, ff = runs.get(SENSE + "VF", vf), runs.get(SENSE + "FF", ff)
    rr = SENSE if SENSE + "FF-radar" in runs else ""
    sl = slice(270, 291)
    fig, ax = plt.subplots(figsize=(6, 5))
    s = vf["obstacle_pos_enu_m"][sl, 1]
    ax.plot(s[:, 0], s[:, 1], "k^-", label="s1 truth")
    for rec, mk, nm in ((ff, "s--", "FF estimate"), (vf, "D-", "VF estimate")):
        est = rec["est_pos_enu_m"][sl, 1]
        ax.plot(est[:, 0], est[:, 1], mk, ms=4, label=nm)
        uu = rec["uav_pos_enu_m"][sl]
        for i in range(uu.shape[1]):
            ax.plot(uu[:, i, 0], uu[:, i, 1], ":" if rec is ff else "-", lw=0.7, color="gray")
    ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.legend(); ax.set_title("Fig. 10: x-y view, 270-290 s")
    save(fig, "fig10_vfeo_xy.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for rec, nm in ((ff, "FF 20 dB"), (vf, "VF 20 dB"), (runs.get(rr + "FF-radar", ff), "FF radar SNR"), (runs.get(rr + "VF-radar", vf), "VF radar SNR")):
        ax.plot(t[sl], M.obstacle_errors(rec)[sl, 1], "o-", ms=3, label=nm)
    ax.axhline(vf.meta["zeta_m"], color="k", ls=":", label="zeta")
    ax.set_yscale("log"); ax.set_xlabel("t (s)"); ax.set_ylabel("|s_hat - s| (m)"); ax.legend(fontsize=7)
    ax.set_title("Fig. 11: obstacle positioning error")
    save(fig, "fig11_obstacle_error.png")
    # Fig. 13: formation at 276 / 278 s
    fig, axs = plt.subplots(1, 2, figsize=(9, 4))
    for ax, tt in zip(axs, (276, 278)):
        k = tt
        lpk = vf["leader_pos_enu_m"][k]
        th = np.linspace(0, 2 * np.pi, 100)
        ax.plot(lpk[0] + 20 * np.cos(th), lpk[1] + 20 * np.sin(th), "k--", lw=0.7)
        ax.plot(ff["uav_pos_enu_m"][k, :, 0], ff["uav_pos_enu_m"][k, :, 1], "o", mfc="none", label="FF")
        ax.plot(vf["uav_pos_enu_m"][k, :, 0], vf["uav_pos_enu_m"][k, :, 1], "s", label="VF")
        ax.plot(*vf["obstacle_pos_enu_m"][k, 1, :2], "k^", label="s1")
        ax.set_aspect("equal"); ax.set_title(f"Fig. 13: {tt} s"); ax.legend(fontsize=7)
    save(fig, "fig13_formation_276_278.png")
    vf = av_vf
    # Fig. 14-17: avoidance
    # Fig. 14 in the world frame (s2 crosses the chase fast); Fig. 16 relative to s1 (the formation flies
    # with s1, so only u_i - s1 shows the avoidance), UAVs that come within 25 m
    for name, o, win, ttl, rel in (("fig14_avoid_chasing.png", 0, slice(0, 8), "Fig. 14: avoidance, chasing (s2)", False),
                                   ("fig16_avoid_following.png", 1, slice(270, 340),
                                    "Fig. 16: avoidance, following (s1), x-y relative to s1", True)):
        fig, ax = plt.subplots(figsize=(6, 5))
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        s = vf["obstacle_pos_enu_m"][win, o]
        ref = s if rel else np.zeros_like(s)
        for rec, ls in ((na, "--"), (vf, "-")):
            uu = rec["uav_pos_enu_m"][win] - ref[:, None, :]
            for i in range(uu.shape[1]):
                if rel and not np.nanmin(np.linalg.norm(uu[:, i], axis=1)) < 25.0:
                    continue
                ax.plot(uu[:, i, 0], uu[:, i, 1], ls, marker="." if ls == "-" else None, lw=0.9,
                        color=colors[i % len(colors)], label=f"u{vf.meta['uav_ids'][i]}" if ls == "-" else None)
        if rel:
            ax.plot([0.0], [0.0], "k^", ms=8, label=f"{vf.meta['obstacles'][o]['name']}")
        else:
            ax.plot(s[:, 0], s[:, 1], "k-.", marker="^", lw=1.5, label=f"{vf.meta['obstacles'][o]['name']} (truth)")
        d = np.linalg.norm(vf["uav_pos_enu_m"][win] - vf["obstacle_pos_enu_m"][win, o][:, None, :], axis=2)
        if np.isfinite(d).any():
            kk = int(np.argmin(np.where(np.isfinite(d), d, np.inf).min(axis=1)))
            th = np.linspace(0, 2 * np.pi, 60)
            c0 = np.zeros(3) if rel else s[kk]
            ax.plot(c0[0] + vf.meta["r_s_m"] * np.cos(th), c0[1] + vf.meta["r_s_m"] * np.sin(th), "k:", lw=0.8,
                    label="r_s" if rel else "r_s at closest sample")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)" + (" - x_s1" if rel else "")); ax.set_ylabel("y (m)" + (" - y_s1" if rel else ""))
        ax.set_title(ttl + "\n(dashed: avoidance off)"); ax.legend(fontsize=7)
        save(fig, name)
        # the 3-D distance to the obstacle over time (the x-y view hides the vertical part)
        fig, ax = plt.subplots(figsize=(7, 3.5))
        tt = vf["time_s"][win]
        for rec, ls in ((na, "--"), (vf, "-")):
            dd = np.linalg.norm(rec["uav_pos_enu_m"][win] - rec["obstacle_pos_enu_m"][win, o][:, None, :], axis=2)
            for i in range(dd.shape[1]):
                if np.isfinite(dd[:, i]).any() and np.nanmin(dd[:, i]) < 25.0:
                    ax.plot(tt, dd[:, i], ls, lw=0.9, color=colors[i % len(colors)],
                            label=f"u{vf.meta['uav_ids'][i]}" + (" (avoidance off)" if ls == "--" else ""))
        ax.axhline(vf.meta["r_s_m"], color="k", ls=":", label="r_s")
        ax.axhline(float(np.max(M.collision_distances(vf))), color="r", ls=":", label="collision distance")
        ax.set_xlabel("t (s)"); ax.set_ylabel(f"|u_i - {vf.meta['obstacles'][o]['name']}| (m)"); ax.legend(fontsize=7)
        ax.set_title(ttl.split(",")[0] + f": distance to {vf.meta['obstacles'][o]['name']}")
        save(fig, name.replace(".png", "_distance.png"))
    for name, win, ttl in (("fig15_error_chasing.png", slice(0, 21), "Fig. 15: following error, chasing"),
                           ("fig17_error_following.png", slice(250, 351), "Fig. 17: following error, following")):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t[win], e[win], lw=0.9)
        act = vf["avoid_active"].any(axis=1)
        tw = t[:-1][win.start:win.stop][act[win.start:win.stop]] if win.stop <= len(act) else []
        for x in tw:
            ax.axvspan(x, x + 1, color="orange", alpha=0.2, lw=0)
        ax.set_xlabel("t (s)"); ax.set_ylabel("e_d (m)"); ax.set_title(ttl + " (shaded: avoidance active)")
        save(fig, name)
    return paths


def awpf_evaluation(awpf_dir: Path, out: Path, seeds=(0, 1, 2)) -> tuple[list[Path], list[tuple]]:
    """Fig. 8, 9 and v of the AWPF helper: runs its ``scripts/eval_awpf.py`` on the training runs in
    ``awpf_dir`` (``<variant>_paper_s<seed>/``) into ``out/awpf_eval`` and turns its
    ``results.json`` into table rows (AWPF 1.7 m, FWPF 2 / 2.8 m, 21-124 %, convergence episodes)."""
    import json
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[2] / "scripts" / "eval_awpf.py"
    dest = out / "awpf_eval"
    na = [("AWPF / FWPF evaluation (Fig. 8, 9)", "-", "not available", "")]
    if not script.is_file() or not any(Path(awpf_dir).glob("*_paper_s*/actor.pt")):
        na[0] = (na[0][0], "-", "not available", f"no trained runs <variant>_paper_s<seed>/actor.pt under {awpf_dir}")
        return [], na
    cmd = [sys.executable, str(script), "--runs", str(awpf_dir), "--out", str(dest), "--seeds", *map(str, seeds)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    res_path = dest / "results.json"
    if proc.returncode != 0 or not res_path.is_file():
        na[0] = (na[0][0], "-", "failed", (proc.stderr or proc.stdout).strip().splitlines()[-1:] or "")
        return [], na
    res = json.loads(res_path.read_text())["variants"]
    paper_err = {"awpf": 1.7, "fwpf-d": 2.0, "fwpf-dv": 2.8, "fwpf-d-f": float("nan")}
    paper_conv = {"awpf": 160, "fwpf-d": 85, "fwpf-dv": 265, "fwpf-d-f": float("nan")}
    rows = []
    for v, d in res.items():
        sm = d["summary"]
        pe, pc = paper_err.get(v, float("nan")), paper_conv.get(v, float("nan"))
        rows.append((f"{sm['variant']} following error (mission, {sm['seeds']} seeds)",
                     "worst" if v == "fwpf-d-f" else f"{pe} m", f"{sm['err_mean']:.3f} +- {sm['err_sd']:.3f} m",
                     "" if not np.isfinite(pe) else f"{sm['err_mean'] - pe:+.3f} m"))
        if "conv_eval_mean" in sm:       # on the noise-free evaluation return (the meaningful one)
            rows.append((f"{sm['variant']} episodes to convergence (evaluation return)",
                         "slowest" if v == "fwpf-d-f" else f"{pc}",
                         f"{sm['conv_eval_mean']:.0f} (max {sm['conv_eval_max']:.0f})",
                         "" if not np.isfinite(pc) else f"{sm['conv_eval_mean'] - pc:+.0f}"))
        rows.append((f"{sm['variant']} episodes to convergence (training return)",
                     "slowest" if v == "fwpf-d-f" else f"{pc}",
                     f"{sm['conv_mean']:.0f} (max {sm['conv_max']:.0f})",
                     ("" if not np.isfinite(pc) else f"{sm['conv_mean'] - pc:+.0f}; ")
                     + "the +-10 % spread of the noisy per-episode return (random paths), not convergence"))
    if "awpf" in res:
        ea = res["awpf"]["summary"]["err_mean"]
        imp = [(res[v]["summary"]["err_mean"] / ea - 1.0) * 100.0 for v in res if v != "awpf"]
        if imp:
            rows.append(("AWPF accuracy improvement over the references", "21 % to 124 %",
                         f"{min(imp):.0f} % to {max(imp):.0f} %", "(e_ref / e_AWPF - 1)"))
    figs = [p for p in (dest / "fig8_reward.png", dest / "fig9_error.png", dest / "figv_velocity.png") if p.is_file()]
    return figs, rows


def vfeo_event_table(runs, names=("VF", SENSE + "VF", SENSE + "VF-radar", SENSE + "VF-always",
                                  SENSE + "VF-conf90")) -> str:
    """Every cycle with predicted eps_P(k+1) > zeta in the given runs (markdown), with the fix's
    eps_P at k+1 and P(|e| < zeta) under its CRLB (what a single fix can be expected to meet)."""
    lines = ["| run | t (s) | obstacle | predicted eps_P(k+1) m | VFEO run | VFEO optimum eps_P m | fix eps_P at k+1 m | "
             "P(err < zeta) from CRLB | actual error at k+1 m | < zeta |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for nm in names:
        if nm not in runs:
            continue
        for e in M.vfeo_events(runs[nm]):
            lines.append(f"| {nm} | {e.time_s:.0f} | {e.obstacle} | {e.predicted_eps_p_m:.3f} | {'yes' if e.triggered else 'gated'} | "
                         f"{e.vfeo_eps_p_m:.3f} | {e.fix_eps_p_m:.3f} | {e.p_below_zeta:.3f} | {e.actual_error_next_m:.3f} | "
                         f"{'yes' if e.below_zeta else 'no'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="skyweave reproduce", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper", help="avoidance scenario name or TOML file (default: paper)")
    ap.add_argument("--sensing-scenario", default="paper_vfeo",
                    help="VFEO sensing scenario (Section VI-B, default: paper_vfeo; '' to skip)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default out/reproduce)")
    ap.add_argument("--actor", default="", help="fly this actor file instead of the shipped policy")
    ap.add_argument("--deadbeat", action="store_true", help="fly the analytic deadbeat follower (no policy)")
    ap.add_argument("--retrain", action="store_true", help="train the AWPF paper policy first (companion.awpf.train)")
    ap.add_argument("--awpf-dir", default="out/awpf", help="AWPF training runs (for Fig. 8/9)")
    ap.add_argument("--seeds", type=int, default=5, help="Monte Carlo seeds for the FF vs VF statistics (0: skip)")
    add_docs_flag(ap)
    a = ap.parse_args(argv)
    setup_logging()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scn = load_scenario(a.scenario)
    sens = load_scenario(a.sensing_scenario) if a.sensing_scenario else None
    if a.retrain:
        from companion.awpf.train import DdpgConfig, train

        run_dir = out / "awpf_retrain"
        train(DdpgConfig(variant="awpf", dynamics="paper", seed=0, episodes=200, out_dir=str(run_dir)))
        a.actor = str(run_dir / "actor.pt")
    if a.deadbeat:
        scn = scn.replace(follower=replace(scn.follower, kind="deadbeat"))
    elif a.actor:
        scn = scn.replace(follower=replace(scn.follower, actor_file=a.actor))
    if sens is not None:
        sens = sens.replace(follower=scn.follower)
    try:
        follower = make_follower(scn)
        name = getattr(follower, "name", "policy")
    except ValueError as exc:
        log.warning("no usable AWPF policy (%s); flying the analytic deadbeat follower instead", exc)
        follower = DeadbeatFollower(scn.dt_s)
        name = "deadbeat (no shipped policy)"
    t0 = time.perf_counter()
    runs = _runs(scn, follower, sensing_scn=sens)
    for k, r in runs.items():
        save_run(r, out / f"mission_{k}")
    mc = monte_carlo(sens if sens is not None else scn, follower, range(a.seeds)) if a.seeds > 0 else None
    figs = figures(runs, out)
    f89, awpf_rows = awpf_evaluation(Path(a.awpf_dir), out)
    md = table(runs, name, awpf_rows, mc, a.seeds)
    (out / "table.md").write_text(md + "\n")
    (out / "vfeo_events.md").write_text(vfeo_event_table(runs) + "\n")
    print(md)
    print(f"\nfollower: {name}; {len(runs) + 4 * a.seeds} missions in {time.perf_counter() - t0:.1f} s; figures: "
          f"{', '.join(p.name for p in figs + f89)} -> {out}")
    if a.docs:
        write_bench_page(bench_page_path("reproduction"), "Paper reproduction: paper vs ours",
                         command_line("scripts/skyweave reproduce", argv), md, notes=f"follower: {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
