"""Dotted paths into a scenario TOML document (pure).

A path names one value of the scenario's TOML tables, generically (any table, present or not:
``links.zenoh.all.loss_prob``, ``follower.kind``, ``environment.wind.speed_mps``,
``uav[2].start_enu_m``, ``duration_s``). Segments are separated by ``.``; ``name[i]`` indexes
an array of tables (``[[uav]]``, 0-based). Missing tables on the way are created; whether the
leaf is a known scenario field is the scenario validator's business
(:func:`companion.scenario.scenario_from_dict`), which names the field in its error.
"""

from __future__ import annotations

import copy
import re
from typing import Any

_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_\-]*)(?:\[(\d+)\])?$")


def parse_path(path: str) -> list[tuple[str, int | None]]:
    """``"uav[2].start_enu_m"`` -> ``[("uav", 2), ("start_enu_m", None)]``; ``ValueError`` on a bad path."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"path must be a non-empty string, got {path!r}")
    out = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise ValueError(f"bad path segment {seg!r} in {path!r} (expected name or name[index])")
        out.append((m.group(1), None if m.group(2) is None else int(m.group(2))))
    return out


def set_path(doc: dict, path: str, value: Any) -> dict:
    """A deep copy of ``doc`` with ``path`` set to ``value`` (intermediate tables created).
    ``ValueError`` when the path runs through a non-table or an index out of range."""
    out = copy.deepcopy(doc)
    node: Any = out
    segs = parse_path(path)
    for n, (name, idx) in enumerate(segs):
        last = n == len(segs) - 1
        if not isinstance(node, dict):
            raise ValueError(f"{path}: {'.'.join(s for s, _ in segs[:n])} is not a table")
        if idx is None:
            if last:
                node[name] = value
            else:
                node = node.setdefault(name, {})
            continue
        arr = node.get(name)
        if not isinstance(arr, list) or not 0 <= idx < len(arr):
            size = len(arr) if isinstance(arr, list) else 0
            raise ValueError(f"{path}: index {idx} out of range ({name} has {size} entries)")
        if last:
            arr[idx] = value
        else:
            node = arr[idx]
    return out


def apply_overrides(doc: dict, overrides: dict[str, Any]) -> dict:
    """``doc`` with every ``path -> value`` of ``overrides`` set, in sorted path order (deterministic)."""
    out = doc
    for path in sorted(overrides):
        out = set_path(out, path, overrides[path])
    return out
