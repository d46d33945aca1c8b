"""Fig. 8 (training reward per episode) and Fig. 9 (following error per episode) from the shipped
training logs (:func:`sitl.reproduce.awpf.load_training_logs`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.awpf import evaluate as E
from sitl.reproduce.awpf import LABEL, PAPER_CONVERGENCE, PAPER_ERROR_M
from sitl.reproduce.plotting import plt, save


def _ma(x, w=10):
    """Trailing ``w``-episode mean ignoring NaN episodes (an evaluation episode that never reached the
    following phase has no following error); NaN where a window holds none."""
    x = np.asarray(x, dtype=np.float64)
    if x.size < w:
        return x
    ok = np.isfinite(x)
    s = E.moving_average(np.where(ok, x, 0.0), w)
    n = E.moving_average(ok.astype(np.float64), w) * w
    return np.where(n > 0, s * w / np.maximum(n, 1), np.nan)


#: Line styles, so that curves that overlap stay distinguishable.
STYLE = {"awpf": "-", "fwpf-d": "--", "fwpf-dv": "-.", "fwpf-d-f": ":"}


def _actor_start(log: dict):
    """First episode with an actor update (finite ``actor_loss``), None if none."""
    a = log.get("actor_loss")
    if a is None or not np.isfinite(a).any():
        return None
    return int(log["episode"][int(np.argmax(np.isfinite(a)))])


def fig08_09(logs: dict, out: Path, target_episodes: int = 200):
    """Both figures; a variant with fewer than ``target_episodes`` logged episodes is drawn as far as
    it goes and named so in the legend."""
    infos = []
    for name, pf, col, ylab, ttl in (("fig08_reward.png", "8", "return", "episode return", "Fig. 8: reward per episode"),
                                     ("fig09_error.png", "9", "following_error_m", "following error (m)",
                                      "Fig. 9: following error per episode")):
        fig, ax = plt.subplots(figsize=(8, 4))
        parts = []
        for v, d in logs.items():
            lg = d["log"]
            ev = d.get("eval", {})
            src = ev if (pf == "9" and col in ev and ev[col].size) else lg
            if col not in src or not src[col].size:
                continue
            ep = src["episode"]
            n = int(lg["episode"].size) if "episode" in lg else 0
            tag = "" if n >= target_episodes else f" ({n} of {target_episodes} episodes)"
            line, = ax.plot(ep, src[col], lw=0.5, alpha=0.35)
            m = _ma(src[col])
            ax.plot(ep[len(ep) - len(m):], m, lw=1.5, color=line.get_color(), ls=STYLE.get(v, "-"),
                    label=f"{LABEL.get(v, v)}{tag}")
            if pf == "9" and col in src:
                nn = int(np.sum(~np.isfinite(src[col])))
                if nn:
                    parts.append(f"{LABEL.get(v, v)}: {nn} evaluation episodes never reached e_d < 3 m (gaps)")
            parts.append(f"{LABEL.get(v, v)} {n} ep.")
        if not parts:
            ax.plot([], [], " ", label="no shipped training log")
        starts = [_actor_start(d["log"]) for d in logs.values()]
        starts = [x for x in starts if x is not None]
        if starts:
            ax.axvspan(0, min(starts), color="gray", alpha=0.08, lw=0,
                       label="critic burn-in: no actor update before episode "
                       + (f"{min(starts)}" if min(starts) == max(starts) else f"{min(starts)}-{max(starts)}")
                       + " (the residual is 0: the reach law alone)")
        ref = PAPER_CONVERGENCE if pf == "8" else PAPER_ERROR_M
        ax.set_xlabel("episode"); ax.set_ylabel(ylab + (" (greedy evaluation episode)" if pf == "9" else ""))
        if pf == "9":
            ax.set_yscale("log")
        ax.set_title(ttl + " (thin: per episode, thick: 10-episode mean)")
        ax.plot([], [], " ", label="paper: " + ", ".join(f"{LABEL[k]} {x}" for k, x in ref.items() if np.isfinite(x))
                + (" episodes to converge" if pf == "8" else " m"))
        ax.legend(fontsize=7)
        infos.append(save(fig, out, name, pf, f"{ttl} from companion/awpf/policies/training ({'; '.join(parts) or 'none'})"))
    return infos
