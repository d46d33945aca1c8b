"""Benchmark pages of the documentation: ``docs/bench/<name>.md``, written by the benchmarks.

Each benchmark's ``main`` takes ``--docs`` (off by default, so tests and quick runs never touch
the docs). With it, the benchmark ends by calling :func:`write_bench_page`, which (re)writes the
whole page: a title, the command that regenerates it, when and where it was measured (UTC date,
``uptime`` load average, CPU count), the table exactly as the benchmark printed it, and its plots
(copied next to the page, because ``out/`` is not committed). Nothing on such a page is edited by
hand; text that explains the numbers belongs on the subsystem's page (``docs/<subsystem>.md``),
which links here.

:func:`render_bench_page` is the pure part (strings in, markdown out); :func:`write_bench_page`
and :func:`measured_on_here` touch the file system and the machine.
"""

from __future__ import annotations

import logging
import os
import shlex
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
DOCS_BENCH_DIR = REPO_ROOT / "docs" / "bench"
#: The line prefix that names the regenerating command on every page (tests/unit/test_docs.py reads it).
REGENERATE_PREFIX = "Regenerate with: "
DOCS_FLAG = "--docs"
DOCS_FLAG_HELP = "also rewrite the benchmark's page docs/bench/<name>.md (default: off)"


def add_docs_flag(parser) -> None:
    """Add the ``--docs`` switch (store_true, default off) to a benchmark's argparse parser."""
    parser.add_argument(DOCS_FLAG, action="store_true", help=DOCS_FLAG_HELP)


def bench_page_path(name: str) -> Path:
    """``docs/bench/<name>.md`` of this checkout; ``name`` is a bare file stem such as ``sensing``."""
    if not name or "/" in name or name.startswith(".") or name != name.strip():
        raise ValueError(f"name: not a bare page name: {name!r}")
    return DOCS_BENCH_DIR / f"{name}.md"


def command_line(program: str, argv: Sequence[str] | None) -> str:
    """The command as a user types it: ``program`` plus the benchmark's arguments, with ``--docs``.

    ``argv`` is what the benchmark's ``main`` parsed (``None``: ``sys.argv[1:]``, as argparse does).
    """
    args = list(argv) if argv is not None else sys.argv[1:]
    if DOCS_FLAG not in args:
        args.append(DOCS_FLAG)
    words = [shlex.quote(a) for a in args]
    for i, a in enumerate(args[:-1]):
        if a == BASELINE_FLAG:           # a machine path: the page names the checkout's commit instead
            words[i + 1] = describe_tree(args[i + 1])
    return " ".join([program] + words)


#: The flag whose value is another checkout (bench_mission, profile_mission): shown as its commit.
BASELINE_FLAG = "--baseline"


def describe_tree(path: str | Path) -> str:
    """``<checkout of COMMIT>`` for a git checkout (its HEAD, 7 digits), ``<another checkout>`` when
    git cannot say: a page names what was measured, not a path on the machine that measured it."""
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(path), "rev-parse", "--short=7", "HEAD"], capture_output=True,
                             text=True, timeout=10)
        sha = out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        sha = ""
    return f"<checkout of {sha}>" if sha else "<another checkout>"


def measured_on_here(now_s: float | None = None) -> str:
    """``"2026-12-18 01:02 UTC; cpu count 2; load average (uptime) 1.20 / 2.30 / 3.40"``.

    ``now_s``: POSIX time in seconds (default: now). The load average is the 1 / 5 / 15 min figure
    of ``os.getloadavg`` (what ``uptime`` prints); it says how much the timings are inflated.
    """
    t = time.time() if now_s is None else now_s
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t))
    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "unknown"
    return f"{stamp}; cpu count {os.cpu_count()}; load average (uptime) {load}"


def _is_markdown_table(text: str) -> bool:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return bool(lines) and all(ln.lstrip().startswith("|") for ln in lines)


def render_bench_page(title: str, command: str, table_text: str, *, plot_links: Sequence[str] = (),
                      notes: str = "", measured_on: str, markdown: bool = False) -> str:
    """The markdown of one benchmark page (pure).

    ``table_text`` goes in verbatim: as a markdown table when every non-empty line starts with
    ``|`` or ``markdown`` is true (headings, tables and prose already in markdown), else in a
    fenced ``text`` block (fixed-width tables, mixed text). ``plot_links`` are
    relative paths from the page to its images. Raises ``ValueError`` naming the argument when
    ``title``, ``command`` or ``measured_on`` is empty or ``table_text`` is blank.
    """
    for field, value in (("title", title), ("command", command), ("measured_on", measured_on)):
        if not value or not value.strip() or "\n" in value:
            raise ValueError(f"{field}: must be one non-empty line")
    if not table_text.strip():
        raise ValueError("table_text: empty")
    body = table_text.strip("\n")
    table = body if markdown or _is_markdown_table(body) else f"```text\n{body}\n```"
    parts = [
        f"# {title}",
        "",
        "<!-- Generated by sitl/docs_page.py: do not edit by hand; rerun the command below. -->",
        "",
        f"{REGENERATE_PREFIX}`{command}`",
        "",
        f"Measured: {measured_on}",
        "",
        table,
    ]
    if plot_links:
        parts += [""] + [f"![{Path(p).stem}]({p})" for p in plot_links]
    if notes.strip():
        parts += ["", notes.strip()]
    return "\n".join(parts) + "\n"


def write_bench_page(path: str | Path, title: str, command: str, table_text: str,
                     plots: Sequence[str | Path] = (), notes: str = "", measured_on: str | None = None,
                     markdown: bool = False) -> Path:
    """(Re)write the whole page ``path`` (normally :func:`bench_page_path`) and return it.

    ``plots``: image files the benchmark wrote (under ``out/``); each is copied into the folder
    ``<page stem>/`` next to the page and linked from it; a missing one is logged and left out.
    ``measured_on``: default :func:`measured_on_here` (now, this machine).
    """
    page = Path(path)
    page.parent.mkdir(parents=True, exist_ok=True)
    links = []
    for plot in plots:
        src = Path(plot)
        if not src.is_file():
            log.warning("docs page %s: plot %s not found, left out", page.name, src)
            continue
        dst_dir = page.parent / page.stem
        dst_dir.mkdir(exist_ok=True)
        shutil.copyfile(src, dst_dir / src.name)
        links.append(f"{page.stem}/{src.name}")
    text = render_bench_page(title, command, table_text, plot_links=links, notes=notes, markdown=markdown,
                             measured_on=measured_on if measured_on is not None else measured_on_here())
    page.write_text(text)
    log.info("wrote %s", page)
    return page
