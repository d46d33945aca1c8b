"""Figures of the path-following and avoidance experiments (paper Fig. 6, 7, v, 14, 15, 16, 17) and
of the VFEO-during-avoidance scenario, from mission records (:mod:`sitl.mission.record`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitl.mission import metrics as M
from sitl.reproduce.plotting import COLORS, circle, plt, save, shade, uav_label, vlines


def _phase_mark(ax, rec) -> None:
    k0 = M.following_phase_start(rec)
    if k0 is not None:
        ax.axvline(rec["time_s"][k0], color="green", ls="-.", lw=0.9, label=f"chasing -> following ({rec['time_s'][k0]:.0f} s)")


def fig06(vf, out: Path, zoom_s: float = 12.0):
    """Fig. 6: 3-D trajectories with the VFT trajectories and the leader, an equal-aspect top view, and
    a zoom on the chase (0 to ``zoom_s``) where the VFTs and the UAVs are apart (after it they coincide
    within the following error, well below the line width of the whole-mission views)."""
    fig = plt.figure(figsize=(19, 5.8))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax2 = fig.add_subplot(1, 3, 2)
    ax3 = fig.add_subplot(1, 3, 3)
    u, vt, lp = vf["uav_pos_enu_m"], vf["vft_nominal_enu_m"], vf["leader_pos_enu_m"]
    kz = int(np.searchsorted(vf["time_s"], zoom_s)) + 1
    for i in range(u.shape[1]):
        c = COLORS[i % len(COLORS)]
        ax.plot(u[:, i, 0], u[:, i, 1], u[:, i, 2], lw=1, color=c, label=uav_label(vf, i))
        ax.plot(vt[:, i, 0], vt[:, i, 1], vt[:, i, 2], lw=0.7, ls=":", color=c)
        ax2.plot(u[:, i, 0], u[:, i, 1], lw=1, color=c, label=uav_label(vf, i))
        ax2.plot(vt[:, i, 0], vt[:, i, 1], lw=0.7, ls=":", color=c)
        ax3.plot(u[:kz, i, 0], u[:kz, i, 1], "-o", ms=2.5, lw=1, color=c, label=uav_label(vf, i))
        ax3.plot(vt[:kz, i, 0], vt[:kz, i, 1], ":x", ms=3, lw=0.9, color=c, label="VFT of " + uav_label(vf, i))
    ax.plot(lp[:, 0], lp[:, 1], lp[:, 2], "k--", lw=1, label="virtual leader")
    ax2.plot(lp[:, 0], lp[:, 1], "k--", lw=1, label="virtual leader")
    ax2.plot([], [], "k:", lw=0.7, label="VFTs (dotted, colour of their UAV)")
    ax3.plot(lp[:kz, 0], lp[:kz, 1], "k--", lw=1, label="virtual leader")
    for a in (ax2, ax3):
        a.plot(u[0, :, 0], u[0, :, 1], "ko", ms=3, label="UAV starts")
    span = np.nanmax(np.nanmax(u, axis=(0, 1)) - np.nanmin(u, axis=(0, 1)))
    ax.set_box_aspect((1, 1, 0.35))
    ax.set_xlabel("x east (m)"); ax.set_ylabel("y north (m)"); ax.set_zlabel("z up (m)", labelpad=2)
    ax.set_title(f"3-D (z exaggerated; horizontal span {span:.0f} m)\ndotted: VFTs (eq. 10-12)")
    ax.legend(fontsize=7, loc="upper left")
    for a, ttl in ((ax2, "top view (equal aspect), whole mission"),
                   (ax3, f"top view, chase 0-{zoom_s:.0f} s (dots / crosses: 1 s cycles)")):
        a.set_aspect("equal", adjustable="datalim")
        a.set_xlabel("x east (m)"); a.set_ylabel("y north (m)"); a.set_title(ttl)
    ax2.legend(fontsize=6)
    ax3.legend(fontsize=6, ncol=2)
    fig.subplots_adjust(wspace=0.5)
    fig.suptitle(f"Fig. 6: path following, AWPF + N-HSF ({vf.meta['scenario']}, {vf.meta['follower']})", y=1.03)
    return save(fig, out, "fig06_trajectories.png", "6",
                "actual (solid) and VFT (dotted) trajectories and the virtual leader; 3-D, equal-aspect top view, "
                f"and a zoom on the chase (0-{zoom_s:.0f} s) where the VFTs and the UAVs are apart")


def fig07(vf, out: Path):
    """Fig. 7: following error e_d (eq. 13) per UAV, with the chase/follow transition and avoidance."""
    t = vf["time_s"]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    e = np.linalg.norm(vf["uav_pos_enu_m"] - vf["vft_nominal_enu_m"], axis=2)
    for i in range(e.shape[1]):
        ax.plot(t, e[:, i], lw=0.8, label=uav_label(vf, i))
    ax.axhline(3.0, color="k", ls=":", label="3 m: following threshold")
    shade(ax, t[:-1], vf["avoid_active"].any(axis=1), label="avoidance active")
    _phase_mark(ax, vf)
    ax.set_yscale("log"); ax.set_xlabel("t (s)"); ax.set_ylabel("e_d = |u_i - u_ie| (m)")
    ax.set_title(f"Fig. 7: following error per UAV ({vf.meta['scenario']})"); ax.legend(fontsize=7, ncol=3)
    return save(fig, out, "fig07_following_error.png", "7",
                "e_d per UAV to its nominal VFT (log scale), following threshold, phase and avoidance marks")


def figv(vf, out: Path):
    """Fig. "v": the formation's mean speed against the leader's in the chasing phase."""
    t = vf["time_s"]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    sp = np.linalg.norm(vf["uav_vel_enu_mps"], axis=2)
    ax.plot(t, sp.mean(axis=1), label="formation mean speed")
    ax.fill_between(t, sp.min(axis=1), sp.max(axis=1), alpha=0.2, label="min-max over UAVs")
    ax.plot(t, np.linalg.norm(vf["leader_vel_enu_mps"], axis=1), "k--", label="virtual leader")
    _phase_mark(ax, vf)
    ax.set_xlim(0, 60); ax.set_xlabel("t (s)"); ax.set_ylabel("speed (m/s)"); ax.legend(fontsize=8)
    ax.set_title("Fig. v: formation velocity during the chase")
    return save(fig, out, "fig_v_velocity.png", "v", "formation mean speed (band: min-max) and the leader's, 0-60 s")


def _dist(rec, o, win):
    return np.linalg.norm(rec["uav_pos_enu_m"][win] - rec["obstacle_pos_enu_m"][win, o][:, None, :], axis=2)


def fig14(vf, na, out: Path):
    """Fig. 14: avoidance of s2 in the chasing phase, top view (equal aspect) and 3-D distance."""
    win = slice(0, 9)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5))
    s = vf["obstacle_pos_enu_m"][win, 0]
    for rec, ls in ((na, "--"), (vf, "-")):
        uu = rec["uav_pos_enu_m"][win]
        for i in range(uu.shape[1]):
            ax.plot(uu[:, i, 0], uu[:, i, 1], ls, marker="." if ls == "-" else None, lw=0.9, color=COLORS[i % len(COLORS)],
                    label=uav_label(vf, i) if ls == "-" else (uav_label(vf, i) + " avoidance off"))
    ax.plot(s[:, 0], s[:, 1], "k-.", marker="^", lw=1.5, label="s2 (truth, 1-6 s)")
    d = _dist(vf, 0, win)
    kk = int(np.nanargmin(np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=1)))
    circle(ax, s[kk], vf.meta["r_s_m"], color="k", ls=":", lw=0.8, label=f"r_s around s2 at {kk} s")
    ax.set_aspect("equal", adjustable="datalim"); ax.set_xlabel("x east (m)"); ax.set_ylabel("y north (m)")
    ax.set_title("top view, 0-8 s (dashed: avoidance off)"); ax.legend(fontsize=6, ncol=2)
    _distance_panel(bx, vf, na, 0, win, "s2")
    fig.suptitle("Fig. 14: obstacle avoidance in the chasing phase (s2)")
    return save(fig, out, "fig14_avoid_chasing.png", "14",
                "top view of the chase past s2 with/without avoidance, r_s circle; 3-D distance to s2 with r_s and collision lines")


def _distance_panel(ax, vf, na, o, win, name, near_m: float = 25.0) -> None:
    t = vf["time_s"][win]
    for rec, ls in ((na, "--"), (vf, "-")):
        dd = _dist(rec, o, win)
        for i in range(dd.shape[1]):
            if np.isfinite(dd[:, i]).any() and np.nanmin(dd[:, i]) < near_m:
                ax.plot(t, dd[:, i], ls, lw=0.9, color=COLORS[i % len(COLORS)],
                        label=uav_label(vf, i) + (" avoidance off" if ls == "--" else ""))
    ax.axhline(vf.meta["r_s_m"], color="k", ls=":", label=f"r_s = {vf.meta['r_s_m']:.0f} m")
    ax.axhline(float(np.max(M.collision_distances(vf))), color="r", ls=":", label="collision distance")
    shade(ax, vf["time_s"][:-1][win][: len(t)], vf["avoid_active"].any(axis=1)[win][: len(t)], label="avoidance active")
    ax.set_xlabel("t (s)"); ax.set_ylabel(f"3-D distance |u_i - {name}| (m)")
    ax.set_title(f"3-D distance to {name} (UAVs within {near_m:.0f} m)"); ax.legend(fontsize=6, ncol=2)


def fig16(vf, na, out: Path, tag: str = "", name: str = "fig16_avoid_following.png", paper_fig: str = "16",
          win=slice(268, 345)):
    """Fig. 16: avoidance of s1 in the following phase: top and side views relative to s1 (so the
    height is visible: the x-y view alone lets a UAV seem to cross the safety circle) and the 3-D distance."""
    fig, axs = plt.subplots(1, 3, figsize=(17, 5))
    s = vf["obstacle_pos_enu_m"][win, 1]
    for rec, ls in ((na, "--"), (vf, "-")):
        rel = rec["uav_pos_enu_m"][win] - s[:, None, :]
        for i in range(rel.shape[1]):
            if not np.nanmin(np.linalg.norm(rel[:, i], axis=1)) < 25.0:
                continue
            lab = uav_label(vf, i) + ("" if ls == "-" else " avoidance off")
            axs[0].plot(rel[:, i, 0], rel[:, i, 1], ls, lw=0.9, color=COLORS[i % len(COLORS)], label=lab)
            h = np.hypot(rel[:, i, 0], rel[:, i, 1])
            axs[1].plot(h, rel[:, i, 2], ls, lw=0.9, color=COLORS[i % len(COLORS)], label=lab)
    for ax in axs[:2]:
        ax.plot([0.0], [0.0], "k^", ms=8, label="s1")
        circle(ax, (0.0, 0.0), vf.meta["r_s_m"], color="k", ls=":", lw=0.8, label="r_s (sphere section)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=6)
    axs[0].set_xlabel("x - x_s1 (m)"); axs[0].set_ylabel("y - y_s1 (m)"); axs[0].set_title("top view relative to s1")
    axs[1].set_xlabel("horizontal distance to s1 (m)"); axs[1].set_ylabel("z - z_s1 (m)")
    axs[1].set_title("side view: height against horizontal distance")
    _distance_panel(axs[2], vf, na, 1, win, "s1")
    fig.suptitle(f"Fig. {paper_fig}: obstacle avoidance in the following phase (s1){tag} (dashed: avoidance off)")
    return save(fig, out, name, paper_fig,
                "relative to s1: top view, side view (height) and 3-D distance with r_s and collision lines" + tag)


def fig_error(vf, out: Path, name: str, paper_fig: str, win: slice, title: str, caption: str):
    """Fig. 15 / 17: following error per UAV in a window, avoidance shaded, VFEO cycles marked (log
    scale when the window spans more than two decades, e.g. the chase)."""
    t = vf["time_s"]
    e = np.linalg.norm(vf["uav_pos_enu_m"] - vf["vft_nominal_enu_m"], axis=2)
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for i in range(e.shape[1]):
        ax.plot(t[win], e[win, i], lw=0.9, label=uav_label(vf, i))
    act = vf["avoid_active"].any(axis=1)
    shade(ax, t[:-1][win], act[win], label="avoidance active")
    tv = t[:-1][win][vf["vfeo_triggered"][:-1][win]]
    vlines(ax, tv, label=f"VFEO ran ({tv.size} cycles)" if tv.size else None)
    if not tv.size:
        ax.plot([], [], " ", label="no VFEO cycle in this window")
    if win.start == 0:
        _phase_mark(ax, vf)
    ew = e[win]
    pos = ew[np.isfinite(ew) & (ew > 0)]
    if pos.size and pos.max() / max(pos.min(), 1e-9) > 100:
        ax.set_yscale("log")
        ax.axhline(3.0, color="k", ls=":", label="3 m: following threshold")
    ax.set_xlabel("t (s)"); ax.set_ylabel("e_d to nominal VFT (m)"); ax.set_title(title)
    ax.legend(fontsize=7, ncol=3)
    return save(fig, out, name, paper_fig, caption)
