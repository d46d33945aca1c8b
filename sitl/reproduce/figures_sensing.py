"""Figures of the sensing experiment (paper Fig. 10, 11, 13, 18): FF vs VF obstacle estimation around
the VFEO events of the VF record (the instants are read from the record, not assumed at 276 / 278 s)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitl.mission import metrics as M
from sitl.reproduce import stats
from sitl.reproduce.plotting import COLORS, circle, plt, save, uav_label, vlines


def event_cycles(vf, t_min_s: float = 250.0) -> np.ndarray:
    """Cycles k where VFEO ran in ``vf`` (``t >= t_min_s``): the fix it improves is at k+1."""
    t = vf["time_s"][:-1]
    return np.flatnonzero(vf["vfeo_triggered"][:-1] & (t >= t_min_s))


def _xy_panel(ax, vf, ff, sl, title):
    s = vf["obstacle_pos_enu_m"][sl, 1]
    for rec, ls, nm in ((ff, ":", "FF"), (vf, "-", "VF")):
        uu = rec["uav_pos_enu_m"][sl]
        for i in range(uu.shape[1]):
            ax.plot(uu[:, i, 0], uu[:, i, 1], ls, lw=0.7, color=COLORS[i % len(COLORS)],
                    label=f"{uav_label(vf, i)} {nm}")
    ax.plot(s[:, 0], s[:, 1], "k^-", ms=5, label="s1 truth")
    for rec, mk, nm in ((ff, "s--", "FF estimate"), (vf, "D-", "VF estimate")):
        est = rec["est_pos_enu_m"][sl, 1]
        ax.plot(est[:, 0], est[:, 1], mk, ms=4, lw=0.8, label=nm)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)"); ax.set_ylabel("y north (m)"); ax.set_title(title)


def fig10_18(vf, ff, out: Path):
    """Fig. 10 (x-y view of the observation window) and Fig. 18 (its zoom on the VFEO events)."""
    ev = event_cycles(vf)
    k0 = int(vf.meta["obstacles"][1]["appear_s"] / vf.meta["dt_s"])
    sl = slice(k0, k0 + 21)
    fig, ax = plt.subplots(figsize=(7, 6))
    _xy_panel(ax, vf, ff, sl, f"Fig. 10: x-y view, {k0}-{k0 + 20} s (UAVs: dotted FF, solid VF)")
    for k in ev:
        ax.annotate(f"{vf['time_s'][k + 1]:.0f} s", vf["est_pos_enu_m"][k + 1, 1, :2], fontsize=6)
    ax.legend(fontsize=6, ncol=2)
    info10 = save(fig, out, "fig10_vfeo_xy.png", "10",
                  f"s1 truth, FF / VF estimates and the UAV paths, {k0}-{k0 + 20} s; VFEO ran at "
                  f"{', '.join(f'{x:.0f}' for x in vf['time_s'][ev]) or 'no'} s (paper: 275 / 277 s)")
    if ev.size:
        zs = slice(int(ev[0]), int(ev[-1]) + 3)
    else:
        zs = slice(k0 + 5, k0 + 9)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.5))
    s = vf["obstacle_pos_enu_m"][zs, 1]
    ax.plot(s[:, 0], s[:, 1], "k^-", ms=7, label="s1 truth")
    for rec, mk, nm in ((ff, "s--", "FF estimate"), (vf, "D-", "VF estimate")):
        est = rec["est_pos_enu_m"][zs, 1]
        ax.plot(est[:, 0], est[:, 1], mk, ms=6, lw=0.8, label=nm)
        for k in range(zs.start, zs.stop):
            ax.plot(*np.stack([rec["est_pos_enu_m"][k, 1, :2], rec["obstacle_pos_enu_m"][k, 1, :2]]).T,
                    color="gray", lw=0.5)
    for k in range(zs.start, zs.stop):
        ax.annotate(f"{vf['time_s'][k]:.0f} s", vf["obstacle_pos_enu_m"][k, 1, :2], fontsize=7,
                    xytext=(-28, -4), textcoords="offset points")
    circle(ax, s[-1], vf.meta["zeta_m"], color="g", ls=":", lw=0.8, label="zeta around the last truth")
    ax.set_aspect("equal", adjustable="datalim"); ax.legend(fontsize=7)
    ax.set_xlabel("x east (m)"); ax.set_ylabel("y north (m)")
    ax.set_title(f"estimates {zs.start}-{zs.stop - 1} s (grey: error vectors)")
    _xy_panel(bx, vf, ff, zs, "formation in the same window")
    bx.legend(fontsize=5, ncol=2)
    fig.suptitle("Fig. 18: zoom of Fig. 10 on the VFEO events")
    info18 = save(fig, out, "fig18_vfeo_zoom.png", "18",
                  f"zoom of Fig. 10 on {zs.start}-{zs.stop - 1} s (the VFEO events of our record; the paper zooms 274-280 s)")
    return [info10, info18]


def fig11(runs: dict, vf, ff, out: Path, prefix: str):
    """Fig. 11: obstacle position error FF vs VF (20 dB and radar-equation SNR), VFEO fixes marked."""
    k0 = int(vf.meta["obstacles"][1]["appear_s"] / vf.meta["dt_s"])
    sl = slice(k0, k0 + 21)
    t = vf["time_s"]
    ev = event_cycles(vf)
    fig, ax = plt.subplots(figsize=(8, 4))
    for key, nm, mk in (("FF", "FF 20 dB", "o-"), ("VF", "VF 20 dB", "^-"), ("FF-radar", "FF radar-equation SNR", "s--"),
                        ("VF-radar", "VF radar-equation SNR", "D--")):
        rec = runs.get(prefix + key)
        if rec is not None:
            ax.plot(t[sl], M.obstacle_errors(rec)[sl, 1], mk, ms=3, lw=0.8, label=nm)
    ax.axhline(vf.meta["zeta_m"], color="k", ls=":", label="zeta")
    vlines(ax, t[ev + 1], label="fix after a VFEO cycle (k+1)")
    if ev.size:
        ax.plot(t[ev + 1], M.obstacle_errors(ff)[ev + 1, 1], "o", mfc="none", mec="r", ms=9, label="FF at those fixes")
    ax.set_yscale("log"); ax.set_xlabel("t (s)"); ax.set_ylabel("|s_hat - s| of s1 (m)")
    ax.set_title(f"Fig. 11: obstacle positioning error ({vf.meta['scenario']})"); ax.legend(fontsize=7)
    e_ff = M.obstacle_errors(ff)[ev + 1, 1]
    e_vf = M.obstacle_errors(vf)[ev + 1, 1]
    cap = ("FF vs VF error of s1; at the fixes after VFEO cycles "
           + ", ".join(f"{t[k + 1]:.0f} s FF {a:.2f} / VF {b:.2f} m" for k, a, b in zip(ev, e_ff, e_vf))
           + " (paper: 276 / 278 s, FF 2.05 / 0.78 m, VF 0.02 / 0.03 m)")
    return save(fig, out, "fig11_obstacle_error.png", "11", cap)


def fig13(vf, ff, out: Path):
    """Fig. 13: the formation at the fixes after the first two VFEO cycles, FF (circles) vs VF (squares),
    relative to the leader, with the displacement arrows."""
    ev = event_cycles(vf)[:2]
    ks = [int(k) + 1 for k in ev] or [int(vf.meta["obstacles"][1]["appear_s"]) + 6]
    fig, axs = plt.subplots(1, len(ks), figsize=(6 * len(ks), 5.2), squeeze=False)
    moved = []
    for ax, k in zip(axs[0], ks):
        lp = vf["leader_pos_enu_m"][k]
        circle(ax, (0.0, 0.0), vf.meta["radius_m"], color="k", ls="--", lw=0.7, label=f"r_f = {vf.meta['radius_m']:.0f} m")
        pf = ff["uav_pos_enu_m"][k] - ff["leader_pos_enu_m"][k]
        pv = vf["uav_pos_enu_m"][k] - lp
        ax.plot(pf[:, 0], pf[:, 1], "o", mfc="none", ms=10, label="FF (uniform)")
        ax.plot(pv[:, 0], pv[:, 1], "s", ms=7, label="VF (VFEO)")
        for a, b in zip(pf, pv):
            ax.annotate("", b[:2], a[:2], arrowprops=dict(arrowstyle="->", color="gray", lw=0.8))
        so = vf["obstacle_pos_enu_m"][k, 1] - lp
        d = so[:2] / max(np.hypot(*so[:2]), 1e-9) * vf.meta["radius_m"] * 0.8
        ax.annotate("", d, (0, 0), arrowprops=dict(arrowstyle="->", color="k", lw=1.2))
        ax.text(d[0], d[1], f" s1, {np.linalg.norm(so):.0f} m", fontsize=7)
        ax.plot([], [], "k-", label="direction of s1 (from the leader)")
        dm = float(np.max(np.linalg.norm(pv - pf, axis=1)))
        moved.append(dm)
        ax.set_aspect("equal", adjustable="datalim")
        if ax is axs[0][len(ks) - 1]:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.set_xlabel("x - x_l (m)"); ax.set_ylabel("y - y_l (m)")
        ax.set_title(f"{vf['time_s'][k]:.0f} s: largest VF-FF shift {dm:.1f} m")
    fig.suptitle("Fig. 13: formation at the fixes after VFEO (relative to the virtual leader)")
    return save(fig, out, "fig13_formation_vfeo.png", "13",
                f"UAV positions FF vs VF at {', '.join(f'{x:.0f}' for x in vf['time_s'][ks])} s (largest shift "
                f"{', '.join(f'{m:.1f}' for m in moved)} m; paper: 276 / 278 s)")


def fig11_mc(mc, out: Path):
    """Fig. 11 over the Monte Carlo: the error at the fix after every VFEO cycle of every seed, FF
    against VF of the same seed and cycle (below the diagonal: VF better), and the per-seed RMS error
    of s1 over 260-300 s."""
    fe, ve = np.array(mc.ff_err_m), np.array(mc.vf_err_m)
    pr = stats.paired_test(fe, ve)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    ax.loglog(fe, ve, "o", ms=4, alpha=0.7, label=f"one VFEO event ({mc.events} over {len(mc.seeds)} seeds)")
    lo = max(min(np.nanmin(fe), np.nanmin(ve)) * 0.8, 1e-4)
    hi = max(np.nanmax(fe), np.nanmax(ve)) * 1.25
    ax.plot([lo, hi], [lo, hi], "k-", lw=0.8, label="FF = VF")
    ax.axhline(mc.zeta_m, color="g", ls=":", label=f"zeta = {mc.zeta_m:g} m")
    ax.axvline(mc.zeta_m, color="g", ls=":")
    ax.set_xlabel("FF error at the fix after VFEO (m)"); ax.set_ylabel("VF error at the same fix (m)")
    ax.set_title(f"per event: VF better in {pr.wins_b}/{pr.n}, sign p = {pr.p_sign:.2g}")
    ax.legend(fontsize=7)
    fr, vr = np.array(mc.ff_rms_m), np.array(mc.vf_rms_m)
    pw = stats.paired_test(fr, vr)
    x = np.arange(len(mc.seeds))
    bx.vlines(x, np.minimum(fr, vr), np.maximum(fr, vr), color="gray", lw=0.8, label="pair of one seed")
    bx.plot(x, fr, "o", ms=5, label="FF (VFEO off)")
    bx.plot(x, vr, "s", ms=5, label="VF (VFEO)")
    bx.axhline(mc.zeta_m, color="g", ls=":", label="zeta")
    bx.set_xlabel("seed"); bx.set_ylabel("RMS error of s1, 260-300 s (m)")
    bx.set_title(f"per seed: VF better in {pw.wins_b}/{pw.n}, Wilcoxon p = {pw.p_wilcoxon:.2g}")
    bx.legend(fontsize=7)
    fig.suptitle(f"Fig. 11 over the Monte Carlo ({mc.snr}): FF vs VF, paired by seed (and VFEO event)")
    return save(fig, out, "fig11_vfeo_mc.png", "11 (Monte Carlo)",
                f"error at the fix after each VFEO cycle, FF vs VF, {mc.events} events / {len(mc.seeds)} seeds, and the "
                "per-seed RMS error: the statistical form of the paper's two FF spikes")
