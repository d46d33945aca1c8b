"""Authority timeline of a mission run (issue 12): per UAV, the companion's authority states
(standby / engaged / suspended / released) with their start times and causes, from the
``authority`` and ``engage-refused`` events of ``uav<id>.json``; ``summary.json``
``authority`` and ``plots/authority.png``."""

from __future__ import annotations

from pathlib import Path

__all__ = ["authority_timeline", "plot_authority", "STATE_ROWS"]

#: plot row of each state (bottom to top)
STATE_ROWS: dict[str, int] = {"released": 0, "standby": 1, "suspended": 2, "engaged": 3}


def authority_timeline(events: list[dict], uav_ids, end_s: float | None = None) -> dict[str, dict]:
    """``{str(uav id): {"segments": [{"state", "from_s", "to_s", "cause"}], "refusals": [...],
    "transitions": n, "final": state}}``: every UAV starts in standby at t = 0 (s); segments end at
    the next transition or ``end_s``."""
    out = {}
    for u in uav_ids:
        mine = sorted((e for e in events if e.get("uav_id") == u and e.get("kind") in ("authority", "engage-refused")),
                      key=lambda e: e.get("time_s", 0.0))
        segs = [{"state": "standby", "from_s": 0.0, "to_s": end_s, "cause": "start"}]
        refusals = []
        for e in mine:
            if e["kind"] == "engage-refused":
                refusals.append({"time_s": e["time_s"], "source": e.get("source"), "reason": e.get("reason")})
                continue
            segs[-1]["to_s"] = e["time_s"]
            segs.append({"state": e["to"], "from_s": e["time_s"], "to_s": end_s, "cause": e.get("cause", "")})
        segs = [s for s in segs if s["to_s"] is None or s["to_s"] > s["from_s"] or s is segs[-1]]
        out[str(u)] = {"segments": segs, "refusals": refusals, "transitions": sum(e["kind"] == "authority" for e in mine),
                       "final": segs[-1]["state"]}
    return out


def plot_authority(timeline: dict[str, dict], out: Path, end_s: float) -> Path:
    """``out/authority.png``: one lane per UAV, the state as a step line (rows of STATE_ROWS),
    refusals as crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    n = max(len(timeline), 1)
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.1 * n + 0.8), sharex=True, squeeze=False)
    for ax, (u, tl) in zip(axes[:, 0], timeline.items()):
        xs, ys = [], []
        for s in tl["segments"]:
            t1 = end_s if s["to_s"] is None else s["to_s"]
            xs += [s["from_s"], t1]
            ys += [STATE_ROWS.get(s["state"], 0)] * 2
        ax.plot(xs, ys, lw=1.5)
        for r in tl["refusals"]:
            ax.plot([r["time_s"]], [STATE_ROWS["standby"]], "rx")
        ax.set_yticks(list(STATE_ROWS.values()), list(STATE_ROWS), fontsize=7)
        ax.set_ylim(-0.5, 3.5)
        ax.set_ylabel(f"u{u}", rotation=0, labelpad=15)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t s")
    fig.suptitle("companion authority (x: engage refused)", fontsize=9)
    path = out / "authority.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
