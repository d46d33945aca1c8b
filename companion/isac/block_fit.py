"""Joint ML refinement of multi-echo fits, one block per sensor, all sensors in one vectorised pass
(issue 14, item 2: the detection speed). The fast detector's refinement
(:mod:`companion.isac.detection` step 4).

Same model and the same Newton sweep as :func:`companion.isac.multi_fit._joint_refine_each`
(per sensor ``p``, ``z_p[m, n] = sum_k g_k exp(-j (a_c[n] r_k + b_c[m] v_k)) + noise``; each sweep:
least-squares gains of the sensor's echoes at the current ``(r, v)``, then every detection one
Newton step on its own residual, the other echoes of its sensor at their current fits). What
differs:

- **Layout.** The detections are padded into a ``[S, K]`` block (``S`` sensors, ``K`` the most
  detections of one), so a sweep is one set of array operations whatever the number of sensors:
  batched matrix products ``[S, M, N] @ [S, N, 3K]`` for the Newton sums, ``[S, K, K]`` Gram
  matrices and a batched solve for the gains. Sums over other sensors are never formed (the
  per-call version built ``[C, 3, 3, C]`` cross sums over all ``C`` detections and masked them).
  Padding slots have a unit Gram diagonal and zero data: zero gain, no coupling.
- **Ridge per sensor.** ``1e-9 trace(G_p) / K_p`` (the per-call version took the trace over every
  sensor of its group), so a batch of sensors gives each sensor the model it gets alone. Each
  sensor's products have the per-call version's shapes and order (one ``[3, M] x [M, K]`` product
  per detection, the same ``einsum``), so one sensor alone (a companion's ``detect`` on its own
  channel, the mission's call) gives bit-identical results to ``_joint_refine_each``.
- **Stop rule per sensor**, as before: a sensor leaves the sweeps when none of its detections
  moved by ``tol`` grid steps.

Arrays: ``sen`` ``[C] int`` (sensor row of each detection), ``r`` ``[C]`` m, ``v`` ``[C]`` m/s,
``z`` ``[P, M_J, N_J] complex128``.
"""

from __future__ import annotations

import numpy as np

from companion.isac.estimators import _newton_step
from companion.isac.multi_fit import _phasors, cis

#: Relative ridge on each sensor's Gram matrix (keeps unresolved pairs finite).
RIDGE_REL: float = 1e-9


def _layout(sen: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(sensors [S], slot [S, K] int, valid [S, K] bool)``: detection index of each block slot
    (padding slots repeat the sensor's first detection and are invalid)."""
    sensors, first, counts = np.unique(sen, return_index=True, return_counts=True)
    order = np.argsort(sen, kind="stable")
    k = int(counts.max())
    pos = np.arange(k)[None, :]
    valid = pos < counts[:, None]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = order[np.where(valid, start[:, None] + pos, start[:, None])]
    return sensors, slot, valid


def _block_sums(zs: np.ndarray, plan, r: np.ndarray, v: np.ndarray):
    """Newton sums of a block: ``data [S, K, 3, 3]`` (``data[s, k, i, l] = sum_mn z_s b_c^i a_c^l
    exp(j(a_c r_sk + b_c v_sk))``) and ``cross [S, K, 3, 3, K]``, the same sums of the unit echo
    ``exp(-j(a_c r_sj + b_c v_sj))`` of each detection ``j`` of the same sensor."""
    s, k = r.shape
    pa, pb = _phasors(plan)
    ur = cis(r.ravel(), pa).reshape(s, k, -1)                                  # [S, K, N]
    ev = cis(v.ravel(), pb).reshape(s, k, -1)                                  # [S, K, M]
    n, m = ur.shape[2], ev.shape[2]
    u = ur[..., None] * plan.a_pow                                              # [S, K, N, 3]
    e = ev[..., None] * plan.b_pow                                              # [S, K, M, 3]
    zu = zs @ u.transpose(0, 2, 1, 3).reshape(s, n, 3 * k)                      # [S, M, 3K]
    zu = zu.reshape(s, m, k, 3).transpose(0, 2, 1, 3)                           # [S, K, M, 3]
    et = e.transpose(0, 1, 3, 2)                                                # [S, K, 3, M]
    data = et @ zu                                                              # [S, K, 3, 3]
    # one [3, M] x [M, K] product per detection (as the per-call version: the same bits)
    em = et @ np.conj(ev).transpose(0, 2, 1)[:, None]                           # [S, K, 3, K]
    un = u.transpose(0, 1, 3, 2) @ np.conj(ur).transpose(0, 2, 1)[:, None]      # [S, K, 3, K]
    return data, em[:, :, :, None, :] * un[:, :, None, :, :]


def _block_gains(d00: np.ndarray, gram: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Least-squares gains ``[S, K]`` from the matched sums ``d00 [S, K]`` and the Gram matrices
    ``gram [S, K, K]`` (invalid slots: unit diagonal, zero data, so zero gain)."""
    k = valid.shape[1]
    pair = valid[:, :, None] & valid[:, None, :]
    eye = np.eye(k, dtype=bool)[None]
    gram = np.where(pair, gram, 0.0)
    ridge = RIDGE_REL * np.real(np.einsum("skk->s", gram)) / valid.sum(axis=1)
    gram = gram + np.where(eye & valid[:, :, None], ridge[:, None, None], 0.0) + (eye & ~valid[:, :, None])
    return np.linalg.solve(gram, np.where(valid, d00, 0.0)[..., None])[..., 0]


def _final_gains(zs, plan, r, v, valid) -> np.ndarray:
    """Gains ``[S, K]`` at the final positions."""
    data, cross = _block_sums(zs, plan, r, v)
    return _block_gains(data[:, :, 0, 0], cross[:, :, 0, 0, :], valid)


def refine_blocks(z: np.ndarray, plan, sen: np.ndarray, r: np.ndarray, v: np.ndarray, max_sweeps: int,
                  tol: float):
    """Joint ML refinement of the detections ``(sen, r, v)`` ``[C]`` (module doc): at most
    ``max_sweeps`` sweeps, a sensor leaves once none of its detections moves by ``tol`` grid steps.
    Returns new ``(r, v, g)`` ``[C]`` (``g`` the least-squares gains at the final positions)."""
    c = sen.size
    if c == 0:
        return r.copy(), v.copy(), np.zeros(0, dtype=np.complex128)
    sensors, slot, valid = _layout(sen)
    zs_all = z[sensors]                                                         # [S, M, N]
    rb, vb = r[slot], v[slot]                                                   # [S, K]
    live = np.arange(sensors.size)
    offdiag = ~np.eye(slot.shape[1], dtype=bool)[None]
    tol_r, tol_v = tol * plan.range_step_m, tol * plan.rate_step_mps
    for _ in range(max_sweeps):
        ok = valid[live]
        data, cross = _block_sums(zs_all[live], plan, rb[live], vb[live])
        g = _block_gains(data[:, :, 0, 0], cross[:, :, 0, 0, :], ok)                         # [L, K]
        w = np.where(offdiag & ok[:, None, :], g[:, None, :], 0.0)              # [L, K, K]
        own = data - np.einsum("skilj,skj->skil", cross, w)
        rl, vl = rb[live], vb[live]
        r2, v2 = _newton_step(own.reshape(-1, 3, 3), plan, rl.ravel(), vl.ravel())
        r2, v2 = r2.reshape(rl.shape), v2.reshape(vl.shape)
        dr, dv = np.abs(r2 - rl), np.abs(v2 - vl)
        rb[live], vb[live] = r2, v2
        done = (dr < tol_r) & (dv < tol_v)
        live = live[~np.all(done | ~ok, axis=1)]
        if live.size == 0:
            break
    g = _final_gains(zs_all, plan, rb, vb, valid)
    r_out, v_out = r.copy(), v.copy()
    g_out = np.zeros(c, dtype=np.complex128)
    r_out[slot[valid]], v_out[slot[valid]], g_out[slot[valid]] = rb[valid], vb[valid], g[valid]
    return r_out, v_out, g_out
