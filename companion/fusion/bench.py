"""Logic of ``scripts/bench_fusion.py`` (issue 3): TWLS vs the formation CRLB, VFEO, latency.

(a) TWLS RMSE / sqrt(tr CRLB_P) over random geometries (half exactly planar) x noise
    draws, at the 20 dB per-UAV sigma and 10x / 100x that sigma.
(b) Triggered VFEO cases (uniform formation gives eps_P(k+1) > zeta): eps_P uniform vs
    ``paper`` vs ``fast``, actual TWLS error before/after, solver time.
(c) Latency per cycle: TWLS + CRLB (record API) and VFEO ``fast`` for several P.

Deterministic: one ``--seed`` feeds one ``numpy.random.Generator``.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.fusion import bench_models
from companion.fusion import formation_crlb as fc
from companion.fusion import twls, vfeo, vft
from companion.fusion._blas import single_thread_blas
from companion.fusion.sensing import per_uav_variances, variance_source
from companion.records import ObstacleEstimate, RangeDopplerReport

RADIUS_M = 20.0
ELEVATIONS_DEG = (10.0, 20.0, 30.0, 45.0, 60.0, 75.0)
LEVELS = (1.0, 10.0, 100.0)


# ----------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------
@dataclass
class Geometries:
    kind: np.ndarray      # [G] str: planar / non-planar / near-planar
    U: np.ndarray         # [G, P, 3]
    Ud: np.ndarray        # [G, P, 3]
    s: np.ndarray         # [G, 3]
    sd: np.ndarray        # [G, 3]
    dist: np.ndarray      # [G] m, obstacle from the leader
    elev_deg: np.ndarray  # [G]


def random_geometry(rng, kind: str, p: int, dist_range=(20.0, 200.0), elevations=ELEVATIONS_DEG):
    """One random formation/obstacle: ``kind`` = ``planar`` (all at the leader's altitude,
    common velocity: the paper's nominal case), ``non-planar`` (altitude offsets in
    +-r_f/2, flatness >= 0.3, 0.5 m/s velocity jitter), ``near-planar`` (+-1 m offsets)."""
    while True:
        lp = np.array([rng.uniform(-200, 200), rng.uniform(-200, 200), rng.uniform(80, 150)])
        hdg = rng.uniform(0, 2 * np.pi)
        lv = rng.uniform(18, 30) * np.array([np.cos(hdg), np.sin(hdg), 0.0])
        ang = vft.uniform_angles(p) + rng.uniform(0, 2 * np.pi)
        U = vft.vft_positions(lp, RADIUS_M, ang)
        Ud = np.tile(lv, (p, 1))
        if kind == "non-planar":
            U[:, 2] += rng.uniform(-RADIUS_M / 2, RADIUS_M / 2, p)
            Ud = Ud + rng.normal(size=(p, 3)) * 0.5
            sv = np.linalg.svd(U[1:] - U[0], compute_uv=False)
            if sv[2] / sv[0] < 0.3:
                continue
        elif kind == "near-planar":
            U[:, 2] += rng.uniform(-1.0, 1.0, p)
        dist = rng.uniform(*dist_range)
        el = np.deg2rad(rng.choice(elevations))
        az = rng.uniform(0, 2 * np.pi)
        s = lp + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        sd = rng.normal(size=3) * 5.0
        if np.min(np.linalg.norm(U - s, axis=1)) < vfeo.R_S_M:
            continue
        return U, Ud, s, sd, dist, np.rad2deg(el)


def make_geometries(rng, n: int, p: int, kinds=("planar", "non-planar")) -> Geometries:
    ks, out = [], []
    for i in range(n):
        k = kinds[i % len(kinds)]
        ks.append(k)
        out.append(random_geometry(rng, k, p))
    U, Ud, s, sd, dist, el = (np.array(x) for x in zip(*out))
    return Geometries(np.array(ks), U, Ud, s, sd, dist, el)


def simulate(rng, g: Geometries, n_draws: int, rv: float, vv: float):
    """Noisy range/range-rate differences ``[G, D, P-1]`` (per-UAV iid Gaussian)."""
    r, rd = fc.ranges_and_rates(g.s, g.sd, g.U, g.Ud)
    G, P = r.shape
    rn = r[:, None, :] + rng.normal(size=(G, n_draws, P)) * np.sqrt(rv)
    rdn = rd[:, None, :] + rng.normal(size=(G, n_draws, P)) * np.sqrt(vv)
    return rn[..., 1:] - rn[..., :1], rdn[..., 1:] - rdn[..., :1]


#: (a) the prior (predicted obstacle position) handed to TWLS is the truth plus this noise, m per axis.
PRIOR_SIGMA_M = 2.0


def twls_ratio(rng, g: Geometries, n_draws: int, rv: float, vv: float, refine_steps: int = 0):
    """Per geometry: RMSE of the TWLS position / sqrt(tr CRLB_P), and of the velocity / eps_V.

    The prior (mirror sign, planar known terms) is the true position plus N(0, PRIOR_SIGMA_M^2)."""
    G, P = g.U.shape[:2]
    rdf, rrf = simulate(rng, g, n_draws, rv, vv)
    N = G * n_draws
    rep = lambda a: np.broadcast_to(a[:, None], (G, n_draws) + a.shape[1:]).reshape((N,) + a.shape[1:])  # noqa: E731
    prior = rep(g.s) + rng.normal(size=(N, 3)) * PRIOR_SIGMA_M
    with np.errstate(all="ignore"):
        out = twls.twls_arrays(rep(g.U), rep(g.Ud), rdf.reshape(N, P - 1), rrf.reshape(N, P - 1),
                               np.full((N, P), rv), np.full((N, P), vv), prior,
                               refine_steps=refine_steps, validate=False)
    ep = np.sum((out.position.reshape(G, n_draws, 3) - g.s[:, None]) ** 2, axis=-1)
    ev = np.sum((out.velocity.reshape(G, n_draws, 3) - g.sd[:, None]) ** 2, axis=-1)
    c = fc.crlb(g.s, g.sd, g.U, g.Ud, np.full((G, P), rv), np.full((G, P), vv))
    eps_p, eps_v = fc.eps_p(c), fc.eps_v(c)
    ep = np.where(np.isfinite(ep), ep, 1e30)
    ev = np.where(np.isfinite(ev), ev, 1e30)
    return np.sqrt(ep.mean(1)) / eps_p, np.sqrt(ev.mean(1)) / eps_v, eps_p


def part_a(rng, n_geom: int, n_draws: int, p: int, rv: float, vv: float, progress):
    geo = make_geometries(rng, n_geom, p)
    near = make_geometries(rng, max(n_geom // 4, 10), p, kinds=("near-planar",))
    rows = {}
    for lvl in progress(LEVELS, desc="(a) TWLS vs CRLB"):
        s2 = lvl * lvl
        sub = np.random.default_rng(rng.integers(2**63))
        seeds = sub.integers(2**63, size=2)
        # same noise for both variants: pure Ho & Xu TWLS, and the default (auto Gauss-Newton)
        ra, rva, eps = twls_ratio(np.random.default_rng(seeds[0]), geo, n_draws, rv * s2, vv * s2, refine_steps=0)
        rg, _, _ = twls_ratio(np.random.default_rng(seeds[0]), geo, n_draws, rv * s2, vv * s2, refine_steps=None)
        rn, _, _ = twls_ratio(np.random.default_rng(seeds[1]), near, n_draws, rv * s2, vv * s2, refine_steps=0)
        rnd, _, _ = twls_ratio(np.random.default_rng(seeds[1]), near, n_draws, rv * s2, vv * s2,
                               refine_steps=None)
        rows[lvl] = dict(ratio=ra, ratio_v=rva, ratio_gn=rg, eps=eps, ratio_near=rn, ratio_near_def=rnd)
    return geo, near, rows


# ----------------------------------------------------------------------------------------
# (b) VFEO on triggered cases
# ----------------------------------------------------------------------------------------
def twls_rmse_at(rng, positions, vel, s, sd, rv, vv, n_draws):
    P = positions.shape[0]
    g = Geometries(np.array(["x"]), positions[None], np.broadcast_to(vel, (P, 3))[None], s[None], sd[None],
                   np.zeros(1), np.zeros(1))
    rdf, rrf = simulate(rng, g, n_draws, rv, vv)
    with np.errstate(all="ignore"):
        out = twls.twls_arrays(np.broadcast_to(g.U[0], (n_draws, P, 3)), np.broadcast_to(g.Ud[0], (n_draws, P, 3)),
                               rdf[0], rrf[0], np.full((n_draws, P), rv), np.full((n_draws, P), vv),
                               np.broadcast_to(s, (n_draws, 3)), validate=False)
    e = np.sum((out.position - s) ** 2, axis=-1)
    return float(np.sqrt(np.mean(np.where(np.isfinite(e), e, 1e30))))


def part_b(rng, n_cases: int, p: int, rv: float, vv: float, n_draws: int, paper_iter: int, progress):
    cases = []
    tries = 0
    pbar = progress(total=n_cases, desc="(b) VFEO triggered cases")
    while len(cases) < n_cases and tries < 200 * n_cases:
        tries += 1
        U, Ud, s, sd, dist, el = random_geometry(rng, "planar", p, dist_range=(60.0, 200.0),
                                                 elevations=(10.0, 20.0, 30.0, 45.0, 60.0))
        lv = Ud[0]
        lp_next = U.mean(axis=0) + lv * vfeo.DT_S
        o_next = np.concatenate([s + sd * vfeo.DT_S, sd])
        ang_now = np.arctan2(U[:, 1] - U[:, 1].mean(), U[:, 0] - U[:, 0].mean())
        planned = vft.vft_positions(lp_next, RADIUS_M, ang_now)
        prob = vfeo.VfeoProblem(obstacle_pos=o_next[:3], obstacle_vel=o_next[3:], leader_pos=lp_next,
                                leader_vel=lv, current_pos=U, range_var=np.full(p, rv), rate_var=np.full(p, vv))
        e_uni = vfeo.eps_p_at(prob, planned)
        if not (e_uni > vfeo.ZETA_M):
            continue
        fast = vfeo.solve_fast(prob, ang_now)
        paper = vfeo.solve_paper(prob, planned, max_iter=paper_iter)
        sub = np.random.default_rng(rng.integers(2**63))
        err_u = twls_rmse_at(sub, planned, lv, o_next[:3], o_next[3:], rv, vv, n_draws)
        err_f = twls_rmse_at(sub, fast.positions, lv, o_next[:3], o_next[3:], rv, vv, n_draws)
        # the paper's result is only approximately on the circle/at altitude: measure it as returned
        err_p = twls_rmse_at(sub, paper.positions, lv, o_next[:3], o_next[3:], rv, vv, n_draws)
        cases.append(dict(dist=dist, elev=el, eps_uniform=e_uni, eps_fast=fast.eps_p_m, eps_paper=paper.eps_p_m,
                          t_fast=fast.solve_time_s, t_paper=paper.solve_time_s, viol_fast=fast.max_violation_m,
                          viol_paper=paper.max_violation_m, err_uniform=err_u, err_fast=err_f, err_paper=err_p,
                          it_paper=paper.iterations))
        pbar.update(1)
    pbar.close()
    return cases, tries


# ----------------------------------------------------------------------------------------
# (c) latency
# ----------------------------------------------------------------------------------------
def _median_time(fn, reps):
    """``(median, minimum)`` wall time of ``fn()`` over ``reps`` calls (after one warm-up)."""
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts))


def part_c(rng, sizes, rv, vv, reps_fuse: int, reps_vfeo: int, progress):
    rows = []
    for p in progress(sizes, desc="(c) latency"):
        radius = max(RADIUS_M, 1.5 * p * vfeo.R_MIN_M / (2 * np.pi))
        lp = np.array([0.0, 0.0, 100.0])
        lv = np.array([25.0, 0.0, 0.0])
        ang = vft.uniform_angles(p) + 0.1
        U = vft.vft_positions(lp, radius, ang)
        Ud = np.tile(lv, (p, 1))
        s = lp + np.array([150.0, 60.0, 50.0])
        sd = np.array([-3.0, 3.0, 1.0])
        r, rd = fc.ranges_and_rates(s, sd, U, Ud)
        r = r + rng.normal(size=p) * np.sqrt(rv)
        rd = rd + rng.normal(size=p) * np.sqrt(vv)
        reps = [RangeDopplerReport(uav_id=i, time_s=0.0, range_m=r[i], range_rate_mps=rd[i], range_var_m2=rv,
                                   range_rate_var_m2ps2=vv, snr_db=20.0, sensor_position_enu_m=U[i],
                                   sensor_velocity_enu_mps=Ud[i]) for i in range(p)]
        prior = ObstacleEstimate(time_s=0.0, position_enu_m=s + 0.5, velocity_enu_mps=sd, covariance=np.eye(6))
        t_fuse = _median_time(lambda: twls.fuse_reports(reps, prior), reps_fuse)
        rvp, vvp = np.full(p, rv), np.full(p, vv)
        args = (U, Ud, r[1:] - r[0], rd[1:] - rd[0], rvp, vvp)
        t_arr = _median_time(lambda: (twls.twls_arrays(*args, s[None], validate=False),
                                      fc.crlb(s, sd, U, Ud, rvp, vvp)), reps_fuse)
        prob = vfeo.VfeoProblem(obstacle_pos=s + sd, obstacle_vel=sd, leader_pos=lp + lv, leader_vel=lv,
                                current_pos=U, range_var=rvp, rate_var=vvp, radius_m=radius)
        t_fast = _median_time(lambda: vfeo.solve_fast(prob, ang), reps_vfeo)
        rows.append(dict(p=p, radius=radius, t_fuse=t_fuse, t_arr=t_arr, t_fast=t_fast))
    return rows


# ----------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------
def _fmt_table(header, rows):
    w = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = lambda r: "| " + " | ".join(str(c).rjust(w[i]) for i, c in enumerate(r)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in rows])


def report_a(geo, near, rows, rv, vv):
    out = []
    hdr = ["sigma", "geometries", "median", "p90", "max", "median default", "p90 default", "median vel",
           "p90 vel"]
    tab = []
    for lvl, d in rows.items():
        for kind in ("planar", "non-planar", "all"):
            m = np.ones(len(geo.kind), bool) if kind == "all" else geo.kind == kind
            r, rg, rv_ = d["ratio"][m], d["ratio_gn"][m], d["ratio_v"][m]
            tab.append([f"{lvl:g}x", f"{kind} ({m.sum()})", f"{np.median(r):.3f}", f"{np.percentile(r, 90):.3f}",
                        f"{r.max():.3g}", f"{np.median(rg):.3f}", f"{np.percentile(rg, 90):.3f}",
                        f"{np.median(rv_):.3f}", f"{np.percentile(rv_, 90):.3f}"])
        rn, rnd = d["ratio_near"], d["ratio_near_def"]
        tab.append([f"{lvl:g}x", f"near-planar +-1 m ({rn.size})", f"{np.median(rn):.3f}",
                    f"{np.percentile(rn, 90):.3f}", f"{rn.max():.3g}", f"{np.median(rnd):.3f}",
                    f"{np.percentile(rnd, 90):.3f}", "", ""])
    out.append("(a) TWLS position RMSE / sqrt(tr CRLB_P) per geometry (velocity: RMSE / eps_V); "
               f"sigma_r = {np.sqrt(rv) * 1e3:.2f} mm, sigma_v = {np.sqrt(vv) * 1e3:.2f} mm/s at 1x.\n"
               "median/p90/max/vel: plain Ho & Xu TWLS (planar mode where coplanar, no Gauss-Newton); "
               "'default' = twls_arrays/fuse_reports default (Gauss-Newton after a near-planar or "
               "ill-conditioned stage 1, Gauss-Newton from the prior after an inconsistent fix). "
               f"Prior = truth + N(0, {PRIOR_SIGMA_M:g} m) per axis.")
    out.append(_fmt_table(hdr, tab))
    # where it departs: distance band x elevation at each level
    bands = [(20, 80), (80, 140), (140, 200)]
    hdr2 = ["sigma", "kind"] + [f"{a}-{b} m" for a, b in bands] + [f"el {e:g}" for e in ELEVATIONS_DEG]
    tab2 = []
    for lvl, d in rows.items():
        for kind in ("planar", "non-planar"):
            m = geo.kind == kind
            cells = []
            for a, b in bands:
                k = m & (geo.dist >= a) & (geo.dist < b)
                cells.append(f"{np.median(d['ratio'][k]):.2f}" if k.any() else "-")
            for e in ELEVATIONS_DEG:
                k = m & np.isclose(geo.elev_deg, e)
                cells.append(f"{np.median(d['ratio'][k]):.2f}" if k.any() else "-")
            tab2.append([f"{lvl:g}x", kind] + cells)
    out.append("\nwhere TWLS departs from the bound: median ratio by obstacle distance and elevation")
    out.append(_fmt_table(hdr2, tab2))
    return "\n".join(out)


def report_b(cases, tries, rv, vv):
    if not cases:
        return "(b) no triggered case found"
    c = {k: np.array([x[k] for x in cases]) for k in cases[0]}
    no_worse = c["eps_fast"] <= c["eps_paper"] * (1 + 1e-6)
    speed = c["t_paper"] / c["t_fast"]
    out = [f"(b) VFEO on {len(cases)} triggered cases (of {tries} drawn; planar P-UAV formation, obstacle 60-200 m, "
           f"20 dB sigma, trigger eps_P(k+1) > {vfeo.ZETA_M} m)"]
    hdr = ["quantity", "median", "p10", "p90"]
    q = lambda x: [f"{np.median(x):.4g}", f"{np.percentile(x, 10):.4g}", f"{np.percentile(x, 90):.4g}"]  # noqa: E731
    tab = [["eps_P uniform (m)"] + q(c["eps_uniform"]), ["eps_P paper VFEO (m)"] + q(c["eps_paper"]),
           ["eps_P fast VFEO (m)"] + q(c["eps_fast"]),
           ["eps_P fast / uniform"] + q(c["eps_fast"] / c["eps_uniform"]),
           ["eps_P fast / paper"] + q(c["eps_fast"] / c["eps_paper"]),
           ["TWLS RMSE uniform (m)"] + q(c["err_uniform"]), ["TWLS RMSE paper VFEO (m)"] + q(c["err_paper"]),
           ["TWLS RMSE fast VFEO (m)"] + q(c["err_fast"]),
           ["solver time paper (ms)"] + q(c["t_paper"] * 1e3), ["solver time fast (ms)"] + q(c["t_fast"] * 1e3),
           ["speed-up paper/fast"] + q(speed), ["paper iterations"] + q(c["it_paper"]),
           ["max violation fast (m)"] + q(c["viol_fast"]), ["max violation paper (m)"] + q(c["viol_paper"])]
    out.append(_fmt_table(hdr, tab))
    out.append(f"fast no worse than paper (eps_P, rel tol 1e-6): {no_worse.mean() * 100:.1f} % of cases "
               f"(need >= 95 %); median speed-up {np.median(speed):.1f}x (need >= 10x); "
               f"worst fast constraint violation {c['viol_fast'].max():.2e} m (need <= 1e-3 m); "
               f"fast below zeta after reshaping: {(c['eps_fast'] <= vfeo.ZETA_M).mean() * 100:.0f} %")
    return "\n".join(out), c


def report_c(rows):
    hdr = ["P", "radius (m)", "fuse_reports TWLS+CRLB (ms)", "min", "arrays TWLS+CRLB (ms)", "min",
           "VFEO fast (ms)", "min"]
    tab = [[r["p"], f"{r['radius']:.1f}", f"{r['t_fuse'][0] * 1e3:.3f}", f"{r['t_fuse'][1] * 1e3:.3f}",
            f"{r['t_arr'][0] * 1e3:.3f}", f"{r['t_arr'][1] * 1e3:.3f}", f"{r['t_fast'][0] * 1e3:.2f}",
            f"{r['t_fast'][1] * 1e3:.2f}"] for r in rows]
    return ("(c) latency per cycle, median and minimum wall time (single process, this machine; "
            "the minimum is the figure least inflated by other jobs)\n" + _fmt_table(hdr, tab))


def plot(path: Path, geo, rows, cb, lat):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    data, labels = [], []
    for lvl, d in rows.items():
        for kind in ("planar", "non-planar"):
            data.append(np.clip(d["ratio"][geo.kind == kind], 0, 10))
            labels.append(f"{lvl:g}x\n{kind}")
    ax[0].boxplot(data, whis=(10, 90), showfliers=True)
    ax[0].set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax[0].axhline(1.0, color="k", lw=0.8)
    ax[0].axhline(1.1, color="r", lw=0.8, ls="--")
    ax[0].set_yscale("log")
    ax[0].set_ylabel("TWLS RMSE / sqrt(tr CRLB_P)  (clipped at 10)")
    ax[0].set_title("(a) TWLS vs formation CRLB")
    if cb is not None:
        ax[1].loglog(cb["eps_uniform"], cb["eps_paper"], "s", mfc="none", label="paper VFEO")
        ax[1].loglog(cb["eps_uniform"], cb["eps_fast"], "o", ms=4, label="fast VFEO")
        ax[1].loglog(cb["eps_uniform"], cb["err_fast"], "x", ms=4, label="fast: TWLS RMSE")
        lim = [cb["eps_uniform"].min() * 0.5, cb["eps_uniform"].max() * 1.5]
        ax[1].plot(lim, lim, "k-", lw=0.8)
        ax[1].axhline(vfeo.ZETA_M, color="r", ls="--", lw=0.8)
        ax[1].set_xlabel("eps_P uniform formation (m)")
        ax[1].set_ylabel("after VFEO (m)")
        ax[1].legend(fontsize=8)
        ax[1].set_title("(b) VFEO on triggered cases")
    ps = [r["p"] for r in lat]
    ax[2].loglog(ps, [r["t_fuse"][0] * 1e3 for r in lat], "o-", label="fuse_reports (TWLS + CRLB)")
    ax[2].loglog(ps, [r["t_arr"][0] * 1e3 for r in lat], "s-", label="arrays (TWLS + CRLB)")
    ax[2].loglog(ps, [r["t_fast"][0] * 1e3 for r in lat], "^-", label="VFEO fast")
    ax[2].axhline(1.0, color="C0", ls=":", lw=0.8)
    ax[2].axhline(20.0, color="C2", ls=":", lw=0.8)
    ax[2].set_xlabel("P (UAVs)")
    ax[2].set_ylabel("median latency (ms)")
    ax[2].legend(fontsize=8)
    ax[2].set_title("(c) latency per cycle")
    from matplotlib.ticker import NullFormatter
    for a_ in ax:
        a_.xaxis.set_minor_formatter(NullFormatter())
    ax[1].yaxis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench_fusion", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[2] / "out" / "bench_fusion",
                    help="output folder for the plot and the table (default out/bench_fusion)")
    ap.add_argument("--seed", type=int, default=20240917)
    ap.add_argument("--geometries", type=int, default=200, help="(a) geometries, half exactly planar")
    ap.add_argument("--draws", type=int, default=200, help="(a) noise draws per geometry")
    ap.add_argument("--uavs", type=int, default=5, help="(a)/(b) formation size P (paper: 5)")
    ap.add_argument("--vfeo-cases", type=int, default=40, help="(b) triggered cases")
    ap.add_argument("--vfeo-draws", type=int, default=200, help="(b) noise draws per formation")
    ap.add_argument("--paper-iter", type=int, default=1000, help="(b) steepest-descent iteration cap of 'paper'")
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 7, 10, 20, 50], help="(c) formation sizes")
    ap.add_argument("--model-draws", type=int, default=300, help="(d) draws per geometry and fusion model")
    ap.add_argument("--baseline-tree", type=Path, default=None,
                    help="(d) another checkout whose fuse_reports is timed in the same run (e.g. main)")
    ap.add_argument("--only-models", action="store_true", help="run part (d) only")
    ap.add_argument("--quick", action="store_true", help="small run (smoke test)")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.geometries, a.draws, a.vfeo_cases, a.vfeo_draws, a.paper_iter = 20, 50, 4, 50, 300
        a.sizes = [5, 10]
        a.model_draws = min(a.model_draws, 30)
    if a.geometries < 2 or a.draws < 2 or a.uavs < 5 or a.vfeo_cases < 1:
        raise ValueError("need --geometries >= 2, --draws >= 2, --uavs >= 5, --vfeo-cases >= 1")
    if a.no_progress:
        class _NoBar:
            def __init__(self, it=None, **_):
                self.it = it

            def __iter__(self):
                return iter(self.it)

            def update(self, _n):
                pass

            def close(self):
                pass
        progress = _NoBar
    else:
        from tqdm import tqdm as progress
    with single_thread_blas():     # small matrices throughout: BLAS threads only add contention
        return _run(a, progress)


def _run(a, progress) -> int:
    rng = np.random.default_rng(a.seed)
    rv, vv = per_uav_variances(20.0)
    t0 = time.perf_counter()
    lines = [f"bench_fusion seed={a.seed} P={a.uavs} variances from {variance_source()}; "
             f"cpu count {os.cpu_count()}, load avg {os.getloadavg()[0]:.2f}"]
    base = bench_models.load_baseline(a.baseline_tree) if a.baseline_tree is not None else None
    drows = bench_models.part_d(np.random.default_rng(a.seed + 4), rv, vv, a.model_draws, 100, base)
    lines.append(bench_models.report_d(drows, a.model_draws, os.getloadavg()[0]))
    if a.only_models:
        text = "\n\n".join(lines)
        print(text)
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "bench_fusion_models.txt").write_text(text + "\n")
        return 0
    geo, near, rows = part_a(np.random.default_rng(rng.integers(2**63)), a.geometries, a.draws, a.uavs, rv, vv,
                             progress)
    lines.append(report_a(geo, near, rows, rv, vv))
    cases, tries = part_b(np.random.default_rng(rng.integers(2**63)), a.vfeo_cases, a.uavs, rv, vv, a.vfeo_draws,
                          a.paper_iter, progress)
    rb = report_b(cases, tries, rv, vv)
    cb = None
    if isinstance(rb, tuple):
        rb, cb = rb
    lines.append(rb)
    lat = part_c(np.random.default_rng(rng.integers(2**63)), a.sizes, rv, vv, 200, 20, progress)
    lines.append(report_c(lat))
    lines.append(f"total {time.perf_counter() - t0:.1f} s, load avg {os.getloadavg()[0]:.2f}")
    text = "\n\n".join(lines)
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bench_fusion.txt").write_text(text + "\n")
    plot(a.out / "bench_fusion.png", geo, rows, cb, lat)
    print(f"wrote {a.out / 'bench_fusion.png'} and {a.out / 'bench_fusion.txt'}")
    return 0
