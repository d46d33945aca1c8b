"""Collapsed stacks (py-spy ``--format raw``) -> top functions and an SVG flame graph (pure).

A collapsed-stack file has one line per distinct stack: ``frame;frame;...;leaf COUNT``, root first,
each frame ``function (file.py:line)`` as py-spy writes it, COUNT = samples of that stack.
:func:`parse_collapsed` reads it, :func:`top_self` ranks the functions by their own (leaf) samples,
:func:`flame_svg` draws the stacks as a flame graph (root at the bottom, widths proportional to
samples, a hover title per box). Strings in, strings out: no file or process here.
"""

from __future__ import annotations

import html
import re
import zlib
from collections import Counter
from dataclasses import dataclass, field

_LINE_NO = re.compile(r":\d+\)$")


def parse_collapsed(text: str) -> Counter:
    """``{(frame, ...): samples}`` from collapsed-stack text; blank or malformed lines are skipped."""
    out: Counter = Counter()
    for line in text.splitlines():
        stack, _, count = line.rstrip().rpartition(" ")
        if not stack or not count.isdigit():
            continue
        out[tuple(stack.split(";"))] += int(count)
    return out


def function_name(frame: str) -> str:
    """``"step (sitl/jsbsim_sim.py:120)"`` -> ``"step (sitl/jsbsim_sim.py)"``: one name per function
    whatever line it was sampled on; site-packages / stdlib paths are cut to their last two parts."""
    name = _LINE_NO.sub(")", frame)
    head, sep, path = name.partition(" (")
    if sep and "/" in path:
        parts = path.rstrip(")").split("/")
        if "site-packages" in parts or "lib" in parts[:-2]:
            path = "/".join(parts[-2:]) + ")"
    return f"{head}{sep}{path}"


#: Leaf frames that are a thread blocked in a wait, not running: py-spy's idle detection (thread
#: state) misses some of them under load, so :func:`top_self` leaves them out by default.
WAIT_LEAVES: frozenset[str] = frozenset({"wait (threading.py)", "Condition.wait (threading.py)",
                                         "Event.wait (threading.py)", "Thread.run (threading.py)",
                                         "select (selectors.py)", "EpollSelector.select (selectors.py)"})


def top_self(stacks: Counter, n: int = 5, exclude: frozenset[str] = WAIT_LEAVES) -> list[tuple[str, float]]:
    """The ``n`` functions with the most self (leaf) samples: ``[(function, share 0..1), ...]``,
    shares of all samples of ``stacks``, largest first (ties by name, so the order is stable).
    Leaves named in ``exclude`` (default :data:`WAIT_LEAVES`: blocked threads) are not ranked
    (their samples still count in the total)."""
    total = sum(stacks.values())
    if total == 0:
        return []
    own: Counter = Counter()
    for stack, c in stacks.items():
        name = function_name(stack[-1])
        if _short(name) in exclude:
            continue
        own[name] += c
    ranked = sorted(own.items(), key=lambda kv: (-kv[1], kv[0]))[:n]
    return [(f, c / total) for f, c in ranked]


def _short(name: str) -> str:
    """``"wait (python3.11/threading.py)"`` -> ``"wait (threading.py)"``."""
    head, sep, path = name.partition(" (")
    return f"{head}{sep}{path.rsplit('/', 1)[-1]}" if sep else name


@dataclass
class _Node:
    name: str
    samples: int = 0
    children: dict[str, "_Node"] = field(default_factory=dict)


def _tree(stacks: Counter) -> _Node:
    root = _Node("all")
    for stack, c in stacks.items():
        node = root
        node.samples += c
        for frame in stack:
            node = node.children.setdefault(frame, _Node(frame))
            node.samples += c
    return root


def _colour(name: str) -> str:
    h = zlib.crc32(name.encode())
    return f"rgb({205 + h % 50},{(h >> 8) % 180 + 40},{(h >> 16) % 55})"


def flame_svg(stacks: Counter, title: str, width_px: int = 1200, row_px: int = 16,
              min_width_px: float = 0.3) -> str:
    """An SVG flame graph of ``stacks``: one box per frame, width = its samples / all samples x
    ``width_px``, stacked ``row_px`` per depth with the root at the bottom; boxes narrower than
    ``min_width_px`` are left out. Hover (``<title>``) gives the frame, samples and share."""
    root = _tree(stacks)
    total = max(root.samples, 1)
    boxes: list[tuple[float, int, float, _Node]] = []      # (x px, depth, width px, node)

    def walk(node: _Node, x: float, depth: int) -> None:
        w = node.samples / total * width_px
        if w < min_width_px:
            return
        boxes.append((x, depth, w, node))
        for ch in sorted(node.children.values(), key=lambda c: c.name):
            walk(ch, x, depth + 1)
            x += ch.samples / total * width_px

    walk(root, 0.0, 0)
    depth_max = max((d for _, d, _, _ in boxes), default=0)
    top_px = 24
    height = top_px + (depth_max + 1) * row_px + 4
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{height}" '
           f'font-family="monospace" font-size="11">',
           f'<text x="4" y="16" font-size="13">{html.escape(title)} ({root.samples} samples)</text>']
    for x, depth, w, node in boxes:
        y = height - 4 - (depth + 1) * row_px
        label = function_name(node.name)
        tip = f"{node.name}: {node.samples} samples, {100.0 * node.samples / total:.2f} %"
        out.append(f'<g><title>{html.escape(tip)}</title><rect x="{x:.2f}" y="{y}" width="{w:.2f}" '
                   f'height="{row_px - 1}" fill="{_colour(node.name)}"/>')
        chars = int(w / 7)
        if chars >= 4:
            text = label if len(label) <= chars else label[:chars - 2] + ".."
            out.append(f'<text x="{x + 2:.2f}" y="{y + row_px - 4}">{html.escape(text)}</text>')
        out.append("</g>")
    out.append("</svg>")
    return "\n".join(out) + "\n"
