"""The mesh record of a label-free mission (issue 14): the MUAV records its tracks by the tracker's
id (``companion.muav_labelfree.LF_ROWS``, no truth); the merge credits them to the obstacles with
the world's truth, so the metrics of every record (obstacle error, eps_P) apply unchanged.
Truth side only (merge, metrics), never fed back.

Per cycle (``T`` cycles, ``S`` slots, ``O`` obstacles, ``P`` UAVs):

=========================  ===============  ===================================================
``lf_track_id``            [T, S]           confirmed track ids the MUAV published (NaN: empty)
``lf_track_state_enu``     [T, S, 6]        their states (ENU m, m/s), as sent
``lf_track_cov``           [T, S, 6, 6]     their covariances, as sent
``lf_track_last_fix_s``    [T, S]           their last fix times, s
``lf_track_obstacle``      [T, S]           obstacle credited (optimal assignment within
                                            :data:`sitl.mission.labelfree.RECORD_MATCH_M`), -1 none
``lf_track_friend``        [T, S]           1: an uncredited track within that distance of a UAV
=========================  ===============  ===================================================

and ``obstacle_est_enu_m`` / ``obstacle_eps_p_m`` [T, O] from the credited tracks.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from companion.muav_labelfree import LF_ROWS  # noqa: F401  (the MUAV's rows)
from sitl.mission.labelfree import RECORD_MATCH_M


def credit(obstacle_pos_enu_m: np.ndarray, track_pos_enu_m: np.ndarray, match_m: float = RECORD_MATCH_M
           ) -> np.ndarray:
    """``[S]`` obstacle index credited to each track (``-1`` none): the optimal assignment of the
    active obstacles ``[O, 3]`` (NaN rows: inactive) to the tracks ``[S, 3]`` (NaN rows: empty slots)
    on the distance, pairs closer than ``match_m`` (m) kept (as :func:`sitl.mission.labelfree.record_tracks`)."""
    X, Y = np.asarray(obstacle_pos_enu_m, float), np.asarray(track_pos_enu_m, float)
    out = np.full(len(Y), -1, dtype=np.int64)
    oi, ti = np.flatnonzero(np.isfinite(X).all(axis=1)), np.flatnonzero(np.isfinite(Y).all(axis=1))
    if not oi.size or not ti.size:
        return out
    d = np.linalg.norm(X[oi][:, None] - Y[ti][None], axis=-1)
    rows, cols = linear_sum_assignment(np.minimum(d, match_m))
    for i, j in zip(rows, cols):
        if d[i, j] < match_m:
            out[ti[j]] = oi[i]
    return out


def merge_labelfree(a: dict, muav: dict, rows: np.ndarray, keep: np.ndarray, T: int, n_obs: int) -> None:
    """Fill ``a`` (the merge's arrays, ``uav_pos_enu_m`` / ``obstacle_pos_enu_m`` already in) from the
    MUAV's label-free rows (``rows`` / ``keep``: where each MUAV row goes); no-op for a labelled run."""
    if "lf_track_id" not in muav:
        return
    S = muav["lf_track_id"].shape[1] if muav["lf_track_id"].ndim == 2 else 0
    for k, shape in (("lf_track_id", (S,)), ("lf_track_state_enu", (S, 6)), ("lf_track_cov", (S, 6, 6)),
                     ("lf_track_last_fix_s", (S,))):
        x = np.full((T,) + shape, np.nan)
        if keep.any():
            x[rows[keep]] = muav[k][keep]
        a[k] = x
    ob = np.full((T, S), np.nan)
    fr = np.full((T, S), np.nan)
    est = np.full((T, n_obs, 3), np.nan)
    eps = np.full((T, n_obs), np.nan)
    for k in range(T):
        ids = a["lf_track_id"][k]
        have = np.isfinite(ids)
        if not have.any():
            continue
        tp = a["lf_track_state_enu"][k, :, :3]
        c = credit(a["obstacle_pos_enu_m"][k], tp)
        ob[k, have] = c[have]
        up = a["uav_pos_enu_m"][k]
        up = up[np.isfinite(up).all(axis=1)]
        dmin = np.linalg.norm(tp[:, None] - up[None], axis=-1).min(axis=1) if len(up) else np.full(S, np.inf)
        fr[k, have] = ((c[have] < 0) & (dmin[have] < RECORD_MATCH_M)).astype(float)
        for s in np.flatnonzero(c >= 0):
            est[k, c[s]] = tp[s]
            eps[k, c[s]] = float(np.sqrt(np.trace(a["lf_track_cov"][k, s, :3, :3])))
    a["lf_track_obstacle"], a["lf_track_friend"] = ob, fr
    a["obstacle_est_enu_m"], a["obstacle_eps_p_m"] = est, eps


def track_counts(a: dict) -> dict:
    """Per run: confirmed track ids ever published, false ones (never credited to an obstacle),
    the ids of those, cycles with a track on a friend, cycles with an uncredited confirmed track."""
    if "lf_track_id" not in a:
        return {}
    ids, ob = a["lf_track_id"], a["lf_track_obstacle"]
    have = np.isfinite(ids)
    ever = {int(i) for i in ids[have]}
    matched = {int(i) for i, o in zip(ids[have], ob[have]) if o >= 0}
    return {"confirmed_track_ids": len(ever), "false_confirmed_tracks": len(ever - matched),
            "false_track_ids": sorted(ever - matched),
            "friend_track_cycles": int((np.nan_to_num(a["lf_track_friend"]) > 0).any(axis=1).sum()),
            "unmatched_confirmed_cycles": int((have & (ob < 0)).any(axis=1).sum())}
