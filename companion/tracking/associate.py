"""Cross-sensor association of unlabelled detections into candidate objects (issue 14, item 3).

A scan holds the detections of P sensors (friend echoes already gated out,
:mod:`companion.tracking.friends`). An object is one detection per sensor or a miss: a
P-dimensional assignment problem. Solved in two stages, each gated:

1. **Track prediction first** (:func:`track_distances`, :func:`assign_to_tracks`). Each track
   hypothesis (state ``x``, covariance ``P_x``; an ambiguous track has two, its mirror images)
   predicts every sensor's range and rate with the absolute model ``h`` (monostatic ranges and
   rates, :func:`companion.fusion.absolute.absolute_model`); detection ``k`` of sensor ``p`` has
   the Mahalanobis distance ``d2 = nu^T S^-1 nu``, ``nu = z_k - h_p(x)``,
   ``S = H_p P_x H_p^T + R_k + N_p`` (``R_k`` = CRLB of the detection, ``N_p`` the navigation
   term), minimum over the track's hypotheses; gate ``d2 <= TRACK_GATE_CHI2`` (2 dof). Per sensor,
   tracks and detections are paired by an optimal 2-D assignment (Hungarian,
   ``scipy.optimize.linear_sum_assignment``) on ``d2``. Cost ``O(T K + P T^3)``.
2. **Initiation from the rest** (:func:`initiate`), seed and extend: the strongest remaining
   detection is the seed; another sensor's detection may belong to the same object only if it
   passes the pairwise gates ``|r_b - r_a| <= |u_b - u_a| + g s_r`` (triangle inequality) and
   ``|rdot_b - rdot_a| <= |udot_b - udot_a| + V_REL_MAX_MPS min(2, 2 |u_b - u_a| / max(r_a, r_b)) + g s_v``
   (the lines of sight differ by at most that chord). Three anchor sensors (largest baselines
   from the seed) are enumerated, at most ``MAX_COMBOS`` triples, each scored by the closed-form
   start's whitened cost (:func:`companion.fusion.absolute.absolute_start`, both mirror sides); the best
   ``REFINE_BEST`` are refined (Gauss-Newton, :func:`companion.fusion.absolute.absolute_wls`) and
   extended to every other sensor by the fix's own prediction (gate ``TRACK_GATE_CHI2``); the
   full set is refitted. Cost ``O(min(C^3, MAX_COMBOS) + P C)`` per object, ``C`` the gated
   candidates per sensor.
3. **Ghost rejection**: a combination that intersects in space but is not one object does not
   fit the ``2n`` ranges and rates of its ``n`` detections: its ML cost (chi-square, ``2n - 6``
   dof) must be below the ``FIX_CHI2_PROB`` quantile, with at least ``min_detections``
   detections; a track's set that fails it loses its worst detection and is refitted once.

4. **Range aliases** (:func:`range_ambiguous`): a reflector beyond the unambiguous range
   ``R = c / (4 df)`` shows at ``r - n R`` in every map, and the folded set of a far object fits
   an object ``n R`` nearer on the same line of sight (measured, default JSBSim mission: s1 at
   1074 m fits at 449 m with cost 5.6, at 1751 m fits at 502 m with cost 0.4, all far below the
   0.999 limit). A candidate is range-ambiguous when its detections with every range unfolded by
   ``n R`` (``n = 1 .. range_folds``) also pass the fix's chi-square test; the tracker does not
   confirm a track on an ambiguous fix (:mod:`companion.tracking.tracks`). The converse does
   not happen at the geometries measured: an object at 150-600 m never fits ``+R`` farther.

Fixes of accepted candidates come from :func:`companion.fusion.twls.fuse_reports` (absolute
model, the track's prediction as prior: it picks the mirror hypothesis or reports
``ambiguous``); the fusion internals are not touched here.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from companion.lazy_scipy import linear_sum_assignment

from companion.chi2 import chi2_ppf
from companion.fusion.absolute import (absolute_covariance, absolute_fix_covariance,
                                       absolute_jacobian, absolute_model, absolute_start, absolute_wls)
from companion.fusion.mirror import reflect_state
from companion.fusion.models import plane_frame
from companion.fusion.obstacle import POS, VEL
from companion.fusion.fuse import fuse_arrays
from companion.records import ObstacleEstimate, RangeDopplerReport
from companion.tracking.clutter import in_ground_band
from companion.tracking.records import Candidate, Scan

#: Track gate: chi-square 2 dof at 0.999 (one detection of one sensor against a prediction).
TRACK_GATE_CHI2: float = 13.82
#: Probability of the fix's chi-square test (ghost rejection): cost <= chi2_{2n-6}^-1(0.999).
FIX_CHI2_PROB: float = 0.999
#: Largest relative speed obstacle - sensor the initiation gate allows, m/s (fixed-wing
#: formation <= 35 m/s plus an obstacle <= 65 m/s).
V_REL_MAX_MPS: float = 100.0
#: Pairwise initiation gate in sigmas.
PAIR_GATE_SIGMA: float = 4.0
#: Most anchor triples scored per seed.
MAX_COMBOS: int = 216
#: Triples refined and extended per seed.
REFINE_BEST: int = 3


@dataclass(frozen=True)
class AssociationConfig:
    """``min_detections``: fewest detections (sensors) of one object (the absolute model needs 3;
    4 leaves 2 dof for ghost rejection); ``nav_pos_var_m2``: per-axis navigation variance of each
    sensor position (m^2, enters ``S`` and the fixes; 0: exact navigation); ``max_new``: most new objects per scan."""

    min_detections: int = 4
    nav_pos_var_m2: float = 0.0
    max_new: int = 8
    #: range-alias test (module doc, step 4): unfolded hypotheses n = 1 .. range_folds tried
    #: (8 x 624.6 m covers the scene model's 5 km of visible range); 0: no test
    range_folds: int = 8
    #: ground-clutter environment (:mod:`companion.tracking.clutter`): a detection in its sensor's
    #: ground Doppler band (flat ground at ``ground_alt_m``, ENU up m) does not seed a new object
    ground_seed_gate: bool = False
    ground_alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not 3 <= int(self.min_detections) <= 64:
            raise ValueError(f"min_detections must be in [3, 64], got {self.min_detections!r}")
        if not (np.isfinite(self.nav_pos_var_m2) and self.nav_pos_var_m2 >= 0.0):
            raise ValueError("nav_pos_var_m2 must be finite and >= 0")


@lru_cache(maxsize=256)
def fix_chi2_limit(dof: int) -> float:
    """``chi2_dof^-1(FIX_CHI2_PROB)`` (``dof <= 0``: inf, nothing to test)."""
    return chi2_ppf(FIX_CHI2_PROB, dof) if dof > 0 else float("inf")


# --------------------------------------------------------------------------- gating on tracks
def predicted_measurements(state, covariance, position_enu_m, velocity_enu_mps, nav_pos_var_m2: float = 0.0
                           ) -> tuple[np.ndarray, np.ndarray]:
    """``(z [P, 2] (range m, rate m/s), S0 [P, 2, 2])``: each sensor's predicted measurement of the
    object state ``[6]`` and ``H_p P_x H_p^T`` plus the navigation term (without the detection's own
    CRLB, added per detection)."""
    U, Ud = np.asarray(position_enu_m), np.asarray(velocity_enu_mps)
    x = np.asarray(state, dtype=np.float64)
    p = U.shape[0]
    h = absolute_model(x[POS], x[VEL], U, Ud)
    H = absolute_jacobian(x[POS], x[VEL], U, Ud)                          # [2P, 6]
    Hp = np.stack([H[:p], H[p:]], axis=1)                                  # [P, 2, 6]
    S = Hp @ np.asarray(covariance)[None] @ Hp.transpose(0, 2, 1)
    if nav_pos_var_m2 > 0.0:
        S = S + nav_pos_var_m2 * (Hp[:, :, :3] @ Hp[:, :, :3].transpose(0, 2, 1))
    return np.stack([h[:p], h[p:]], axis=1), S


def track_distances(scan: Scan, hypotheses, nav_pos_var_m2: float = 0.0) -> np.ndarray:
    """``d2 [T, K]``: Mahalanobis distance of every detection to every track (module doc, stage 1).
    ``hypotheses``: per track a sequence of ``(state [6], covariance [6, 6])`` (one, or two for an
    ambiguous track); the minimum over them."""
    k = len(scan)
    out = np.full((len(hypotheses), k), np.inf)
    if k == 0:
        return out
    for t, hyps in enumerate(hypotheses):
        for x, P in hyps:
            zp, S0 = predicted_measurements(x, P, scan.position_enu_m, scan.velocity_enu_mps, nav_pos_var_m2)
            zs, Ss = zp[scan.sensor], S0[scan.sensor]
            n0, n1 = scan.range_m - zs[:, 0], scan.range_rate_mps - zs[:, 1]
            a, b, c = Ss[:, 0, 0] + scan.range_var_m2, Ss[:, 0, 1], Ss[:, 1, 1] + scan.range_rate_var_m2ps2
            with np.errstate(all="ignore"):          # nu^T S^-1 nu, S = [[a, b], [b, c]] in closed form
                d2 = (c * n0 * n0 - 2.0 * b * n0 * n1 + a * n1 * n1) / (a * c - b * b)
            out[t] = np.fmin(out[t], np.where(np.isfinite(d2) & (d2 >= 0.0), d2, np.inf))
    return out


def assign_to_tracks(d2: np.ndarray, sensor: np.ndarray, gate: float = TRACK_GATE_CHI2) -> list[list[int]]:
    """Per track the detections it takes (at most one per sensor): per sensor an optimal
    assignment of tracks to detections on ``d2`` ``[T, K]``, pairs beyond ``gate`` dropped."""
    n_t = d2.shape[0]
    out: list[list[int]] = [[] for _ in range(n_t)]
    if n_t == 0:
        return out
    for p in np.unique(sensor):
        cols = np.flatnonzero(sensor == p)
        sub = d2[:, cols]
        if not np.any(sub <= gate):
            continue
        ok = sub <= gate
        if np.all(ok.sum(0) <= 1) and np.all(ok.sum(1) <= 1):   # the gated pairs are a matching: it is optimal
            rows, cc = np.nonzero(ok)
        else:
            rows, cc = linear_sum_assignment(np.where(ok, sub, 1e9))
        for t, c in zip(rows, cc):
            if sub[t, c] <= gate:
                out[t].append(int(cols[c]))
    return out


# --------------------------------------------------------------------------- fixes
def reports_of(scan: Scan, dets) -> list[RangeDopplerReport]:
    """The fusion's records of detections ``dets`` (indices into ``scan``)."""
    out = []
    for i in dets:
        s = int(scan.sensor[i])
        out.append(RangeDopplerReport(int(scan.uav_ids[s]), scan.time_s, float(scan.range_m[i]),
                                      float(scan.range_rate_mps[i]), float(scan.range_var_m2[i]),
                                      float(scan.range_rate_var_m2ps2[i]), float(scan.snr_db[i]),
                                      scan.position_enu_m[s], scan.velocity_enu_mps[s]))
    return out


def _arrays(scan: Scan, dets):
    d = np.asarray(dets, dtype=np.int64)
    s = scan.sensor[d]
    return (scan.position_enu_m[s], scan.velocity_enu_mps[s], scan.range_m[d], scan.range_rate_mps[d],
            scan.range_var_m2[d], scan.range_rate_var_m2ps2[d])


def _nav_cov(n: int, var: float):
    return None if var <= 0.0 else np.broadcast_to(var * np.eye(3), (n, 3, 3)).copy()


def fix_cost(scan: Scan, dets, state, nav_pos_var_m2: float = 0.0) -> tuple[float, np.ndarray]:
    """``(whitened ML cost, per-detection whitened squared residual [n])`` of the absolute model at
    ``state`` for detections ``dets`` (chi-square, ``2n - 6`` dof at the ML fix)."""
    U, Ud, r, rd, rv, vv = _arrays(scan, dets)
    x = np.asarray(state, dtype=np.float64)
    e = np.concatenate([r, rd]) - absolute_model(x[POS], x[VEL], U, Ud)
    n = len(dets)
    if nav_pos_var_m2 <= 0.0:            # C = diag(range var, rate var): no solve
        per = e[:n] * e[:n] / rv + e[n:] * e[n:] / vv
        return float(per.sum()), per
    C = absolute_covariance(x[POS], x[VEL], U, Ud, rv, vv, _nav_cov(n, nav_pos_var_m2))
    w = np.linalg.solve(C, e)
    per = e[:n] * w[:n] + e[n:] * w[n:]
    return float(e @ w), per


def fuse_candidate(scan: Scan, dets, prior: ObstacleEstimate | None, reference_uav: int | None,
                   nav_pos_var_m2: float = 0.0) -> tuple[ObstacleEstimate, float, np.ndarray]:
    """``(fix, cost, per-detection cost)`` of one candidate: :func:`companion.fusion.twls.fuse_reports`
    (absolute model, ``prior`` = the track's prediction or None; through its array entry
    :func:`companion.fusion.fuse.fuse_arrays`, same result). Raises ``ValueError`` as it does."""
    d = np.asarray(dets, dtype=np.int64)
    ids = scan.uav_ids[scan.sensor[d]]
    if len(set(ids.tolist())) != ids.size:
        raise ValueError(f"two detections of one UAV in a candidate: {ids.tolist()}")
    ref = reference_uav if reference_uav in ids else ids[0]
    order = np.argsort(ids != ref, kind="stable")   # the reference first, the others in given order
    nav = None if nav_pos_var_m2 <= 0.0 else float(nav_pos_var_m2)
    # the scan's arrays were validated as DetectionList records: the array entry of fuse_reports
    fix, _ = fuse_arrays(*(a[order] for a in _arrays(scan, d)), prior, time_s=scan.time_s, model="absolute",
                         sensor_pos_cov=nav)
    x = np.concatenate([fix.position_enu_m, fix.velocity_enu_mps])
    cost, per = fix_cost(scan, dets, x, nav_pos_var_m2)
    return fix, cost, per


def mirror_of(scan: Scan, dets, estimate: ObstacleEstimate) -> np.ndarray | None:
    """The other hypothesis ``[6]`` of an ``ambiguous`` fix: the reflection through the best-fit plane
    of its sensors (None for any other status)."""
    if estimate.status != "ambiguous":
        return None
    U, Ud = _arrays(scan, dets)[:2]
    R, _ = plane_frame(U)
    x = np.concatenate([estimate.position_enu_m, estimate.velocity_enu_mps])
    return reflect_state(x, U.mean(axis=0), Ud.mean(axis=0), R[2])


# --------------------------------------------------------------------------- initiation
def pair_gate(scan: Scan, seed: int, cand: np.ndarray) -> np.ndarray:
    """``[len(cand)] bool``: detections ``cand`` that may see the same object as detection ``seed``
    (the triangle-inequality range gate and the line-of-sight rate gate of the module doc)."""
    a = int(scan.sensor[seed])
    b = scan.sensor[cand]
    base = np.linalg.norm(scan.position_enu_m[b] - scan.position_enu_m[a], axis=1)
    dvel = np.linalg.norm(scan.velocity_enu_mps[b] - scan.velocity_enu_mps[a], axis=1)
    s_r = np.sqrt(scan.range_var_m2[seed] + scan.range_var_m2[cand])
    s_v = np.sqrt(scan.range_rate_var_m2ps2[seed] + scan.range_rate_var_m2ps2[cand])
    rmax = np.maximum(scan.range_m[cand], scan.range_m[seed])
    chord = np.minimum(2.0, 2.0 * base / np.maximum(rmax, 1e-9))
    ok_r = np.abs(scan.range_m[cand] - scan.range_m[seed]) <= base + PAIR_GATE_SIGMA * s_r + 1e-9
    ok_v = np.abs(scan.range_rate_mps[cand] - scan.range_rate_mps[seed]) <= \
        dvel + V_REL_MAX_MPS * chord + PAIR_GATE_SIGMA * s_v
    return ok_r & ok_v


def _start_cost(scan: Scan, dets, nav_pos_var_m2: float):
    """Closed-form start on both sides of the sensors' plane: ``(lower cost, its state)``."""
    U, Ud, r, rd, rv, vv = _arrays(scan, dets)
    R, _ = plane_frame(U)
    best = (np.inf, np.full(6, np.nan))
    for side in (1.0, -1.0):
        x = absolute_start(U, Ud, r, rd, rv, vv, R, side=side)
        if np.all(np.isfinite(x)):
            c = fix_cost(scan, dets, x, nav_pos_var_m2)[0]
            if c < best[0]:
                best = (c, x)
    return best


def _extend(scan: Scan, dets: list[int], x, cands: dict[int, np.ndarray], nav_pos_var_m2: float) -> list[int]:
    """Add, per sensor not in ``dets``, the candidate closest to the fix's prediction within the gate."""
    U, Ud, r, rd, rv, vv = _arrays(scan, dets)
    P6, _ = absolute_fix_covariance(x, U, Ud, rv, vv, _nav_cov(len(dets), nav_pos_var_m2))
    if not np.all(np.isfinite(P6)):
        return dets
    used = {int(scan.sensor[i]) for i in dets}
    out = list(dets)
    for s, c in cands.items():
        if s in used or c.size == 0:
            continue
        sub = scan.subset(np.isin(np.arange(len(scan)), c))
        d2 = track_distances(sub, [[(x, P6)]], nav_pos_var_m2)[0]
        j = int(np.argmin(d2))
        if d2[j] <= TRACK_GATE_CHI2:
            out.append(int(c[j]))
    return out


def _best_for_seed(scan: Scan, seed: int, free: np.ndarray, cfg: AssociationConfig):
    """The best accepted detection set of the object seen by ``seed`` (or None): module doc, stage 2-3."""
    s0 = int(scan.sensor[seed])
    cands: dict[int, np.ndarray] = {}
    for s in range(scan.n_sensors):
        if s == s0:
            continue
        c = np.flatnonzero(free & (scan.sensor == s))
        if c.size:
            c = c[pair_gate(scan, seed, c)]
        if c.size:
            cands[s] = c
    if len(cands) + 1 < cfg.min_detections:
        return None
    base = {s: float(np.linalg.norm(scan.position_enu_m[s] - scan.position_enu_m[s0])) for s in cands}
    anchors = sorted(cands, key=lambda s: -base[s])[:3]
    per = max(1, int(round(MAX_COMBOS ** (1.0 / len(anchors)))))
    lists = [cands[s][np.argsort(np.abs(scan.range_m[cands[s]] - scan.range_m[seed]))][:per] for s in anchors]
    scored = []
    for combo in itertools.product(*lists):
        dets = [seed, *map(int, combo)]
        cost, x = _start_cost(scan, dets, cfg.nav_pos_var_m2)
        if np.isfinite(cost):
            scored.append((cost, dets, x))
    scored.sort(key=lambda t: t[0])
    best = None
    for _, dets, x0 in scored[:REFINE_BEST]:
        U, Ud, r, rd, rv, vv = _arrays(scan, dets)
        x, _, _ = absolute_wls(U, Ud, r, rd, rv, vv, x0, _nav_cov(len(dets), cfg.nav_pos_var_m2))
        full = _extend(scan, dets, x, cands, cfg.nav_pos_var_m2)
        if len(full) > len(dets):
            U, Ud, r, rd, rv, vv = _arrays(scan, full)
            x, _, _ = absolute_wls(U, Ud, r, rd, rv, vv, x, _nav_cov(len(full), cfg.nav_pos_var_m2))
        cost = fix_cost(scan, full, x, cfg.nav_pos_var_m2)[0]
        n = len(full)
        if n < cfg.min_detections or not cost <= fix_chi2_limit(2 * n - 6):
            continue
        key = (n, -cost)
        if best is None or key > best[0]:
            best = (key, full)
    return None if best is None else best[1]


def initiate(scan: Scan, free: np.ndarray, cfg: AssociationConfig = AssociationConfig(),
             reference_uav: int | None = None) -> tuple[list[Candidate], np.ndarray]:
    """New candidate objects from the detections where ``free`` ``[K] bool`` (stage 2-3 of the module
    doc), strongest seed first, each accepted set removed before the next seed. Returns the
    candidates (fixes from :func:`fuse_candidate`, no prior) and the detections left unused."""
    free = np.array(free, dtype=bool)
    out: list[Candidate] = []
    tried = np.zeros_like(free)
    if cfg.ground_seed_gate:                # in the ground band: may join an object, never seeds one
        tried |= in_ground_band(scan, cfg.ground_alt_m)
    while len(out) < cfg.max_new:
        pool = np.flatnonzero(free & ~tried)
        if pool.size == 0:
            break
        seed = int(pool[np.argmax(scan.snr_db[pool])])
        tried[seed] = True
        dets = _best_for_seed(scan, seed, free, cfg)
        if dets is None:
            continue
        try:
            fix, cost, _ = fuse_candidate(scan, dets, None, reference_uav, cfg.nav_pos_var_m2)
        except ValueError:
            continue
        if fix.status == "unobservable" or not cost <= fix_chi2_limit(2 * len(dets) - 6):
            continue
        out.append(Candidate(tuple(sorted(dets)), fix, cost, -1, mirror_of(scan, dets, fix)))
        free[dets] = False
    return out, free


def range_ambiguous(scan: Scan, dets, max_range_m: float, cfg: AssociationConfig = AssociationConfig(),
                    estimate: ObstacleEstimate | None = None) -> bool:
    """Module doc step 4: True if the detections ``dets`` with every range unfolded by ``n max_range_m``
    (m; ``n = 1 .. cfg.range_folds``) also fit one object: Gauss-Newton from the candidate's own fix
    ``estimate`` moved ``n max_range_m`` farther along its line of sight from the sensors' centre
    (where the folded object is) and from the closed-form start (both mirror sides); fit if the
    cost is ``<= chi2_{2k-6}^-1(FIX_CHI2_PROB)``. ``max_range_m`` inf: never."""
    if not np.isfinite(max_range_m) or cfg.range_folds <= 0 or len(dets) < 4:
        return False
    U, Ud, r, rd, rv, vv = _arrays(scan, dets)
    R, _ = plane_frame(U)
    nav = _nav_cov(len(dets), cfg.nav_pos_var_m2)
    limit = fix_chi2_limit(2 * len(dets) - 6)
    c = U.mean(axis=0)
    for n in range(1, int(cfg.range_folds) + 1):
        ru = r + n * float(max_range_m)
        starts = [absolute_start(U, Ud, ru, rd, rv, vv, R, side=side) for side in (1.0, -1.0)]
        if estimate is not None:
            los = np.asarray(estimate.position_enu_m) - c
            d = float(np.linalg.norm(los))
            if d > 0:
                starts.insert(0, np.concatenate([c + los * (d + n * float(max_range_m)) / d,
                                                 estimate.velocity_enu_mps]))
        for x0 in starts:
            if not np.all(np.isfinite(x0)):
                continue
            x, _, _ = absolute_wls(U, Ud, ru, rd, rv, vv, x0, nav)
            if not np.all(np.isfinite(x)):
                continue
            C = absolute_covariance(x[POS], x[VEL], U, Ud, rv, vv, nav)
            e = np.concatenate([ru, rd]) - absolute_model(x[POS], x[VEL], U, Ud)
            if float(e @ np.linalg.solve(C, e)) <= limit:
                return True
    return False


def confirm_track_set(scan: Scan, dets: list[int], prior: ObstacleEstimate, track_id: int,
                      cfg: AssociationConfig = AssociationConfig(), reference_uav: int | None = None
                      ) -> Candidate | None:
    """The fix of a track's gated detections with ghost rejection: fused with the track's prediction
    as prior; a set failing the chi-square test loses its worst detection and is refitted once.
    None: fewer than ``min_detections`` or still inconsistent (the track misses this scan)."""
    dets = list(dets)
    for _attempt in range(2):
        if len(dets) < cfg.min_detections:
            return None
        try:
            fix, cost, per = fuse_candidate(scan, dets, prior, reference_uav, cfg.nav_pos_var_m2)
        except ValueError:
            return None
        if fix.status != "unobservable" and cost <= fix_chi2_limit(2 * len(dets) - 6):
            return Candidate(tuple(sorted(dets)), fix, cost, track_id, mirror_of(scan, dets, fix))
        dets.pop(int(np.argmax(per)))
    return None
