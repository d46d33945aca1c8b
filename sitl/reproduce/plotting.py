"""Figure bookkeeping of the reproduction: every figure function returns a :class:`FigureInfo`
whose series / legend counts are read from the matplotlib objects before saving (the test checks
them: every figure with more than one series has a legend)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


@dataclass(frozen=True)
class FigureInfo:
    """One saved figure: file, the paper's figure number, caption line, labelled series, legend."""

    path: Path
    paper_fig: str
    caption: str
    n_series: int
    has_legend: bool

    def as_dict(self) -> dict:
        return {"file": self.path.name, "paper_fig": self.paper_fig, "caption": self.caption,
                "n_series": self.n_series, "has_legend": self.has_legend}


def _labelled(ax) -> int:
    hs, labs = ax.get_legend_handles_labels()
    return len([x for x in labs if x and not x.startswith("_")])


def save(fig, out: Path, name: str, paper_fig: str, caption: str) -> FigureInfo:
    """Count the labelled series and legends of ``fig``, save it as ``out/name`` (PNG) and close it."""
    axes = fig.get_axes()
    n = sum(_labelled(ax) for ax in axes)
    leg = any(ax.get_legend() is not None for ax in axes) or bool(fig.legends)
    p = Path(out) / name
    fig.savefig(p, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return FigureInfo(p, paper_fig, caption, int(n), bool(leg))


def uav_label(rec, i: int) -> str:
    return f"u{rec.meta['uav_ids'][i]}" + (" (MUAV)" if rec.meta["uav_ids"][i] == rec.meta.get("muav_id") else "")


def shade(ax, t, mask, color="orange", label=None, alpha=0.2) -> None:
    """Shade the cycles ``[t_k, t_k + dt)`` where ``mask[k]`` (one legend entry ``label``)."""
    t = np.asarray(t)
    m = np.asarray(mask, dtype=bool)
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    first = True
    for k in np.flatnonzero(m):
        ax.axvspan(t[k], t[k] + dt, color=color, alpha=alpha, lw=0, label=label if first else None)
        first = False


def circle(ax, c, r, **kw) -> None:
    th = np.linspace(0, 2 * np.pi, 120)
    ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), **kw)


def vlines(ax, times, color="purple", label=None, ls="--") -> None:
    for j, x in enumerate(times):
        ax.axvline(x, color=color, ls=ls, lw=0.8, label=label if j == 0 else None)
