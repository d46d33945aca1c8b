"""The docs stay navigable: a short README, no broken relative links, benchmark pages that say how
to regenerate them (issue 11 item 7); and the page writer of :mod:`sitl.docs_page`."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sitl.docs_page import (REPO_ROOT, DOCS_BENCH_DIR, REGENERATE_PREFIX, add_docs_flag, bench_page_path, command_line,
                            measured_on_here, render_bench_page, write_bench_page)

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
MAX_README_LINES = 250
#: the benchmark pages the README promises, one per benchmark that takes --docs
BENCH_PAGES = ("sensing", "fusion", "mission", "faults", "fuzz", "reproduction", "profile", "campaign-faults",
               "weather", "signing", "autopilots", "avoidance", "tracking", "tracking_jsbsim", "rtf_wind",
               "awpf_disturbed")

_FENCE = re.compile(r"^\s*(```|~~~)")
_CODE_SPAN = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def markdown_files() -> list[Path]:
    return [README] + sorted((REPO / "docs").rglob("*.md"))


def relative_links(text: str) -> list[str]:
    """Targets of the markdown links and images outside code blocks and code spans, without
    ``#anchor``; absolute URLs (``scheme:``) and pure anchors are left out."""
    targets, in_fence = [], False
    for line in text.splitlines():
        if _FENCE.match(line):
            in_fence = not in_fence
            continue
        if in_fence:
            continue
        for target in _LINK.findall(_CODE_SPAN.sub("", line)):
            if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
                continue
            targets.append(target.split("#", 1)[0])
    return targets


def broken_links(page: Path) -> list[str]:
    return [t for t in relative_links(page.read_text()) if not (page.parent / t).exists()]


def test_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES}): move detail to docs/"


def test_every_relative_link_points_at_an_existing_file():
    pages = markdown_files()
    assert len(pages) >= 15, [p.name for p in pages]      # README, docs/*.md, docs/bench/*.md
    broken = {str(p.relative_to(REPO)): b for p in pages if (b := broken_links(p))}
    assert not broken, broken


def test_readme_links_every_docs_page():
    linked = {(README.parent / t).resolve() for t in relative_links(README.read_text())}
    pages = set((REPO / "docs").glob("*.md")) | {bench_page_path(n) for n in BENCH_PAGES}
    missing = sorted(str(p.relative_to(REPO)) for p in pages if p.resolve() not in linked)
    assert not missing, missing


def test_link_checker_finds_a_broken_link(tmp_path):
    page = tmp_path / "p.md"
    (tmp_path / "there.md").write_text("x\n")
    page.write_text("[ok](there.md#a) [bad](missing.md) ![img](img/none.png) [web](https://x.org/y.md) "
                    "`[code](nope.md)`\n```\n[fenced](nope2.md)\n```\n[anchor](#here)\n")
    assert broken_links(page) == ["missing.md", "img/none.png"]


@pytest.mark.parametrize("name", BENCH_PAGES)
def test_every_bench_page_names_its_regenerating_command(name):
    page = bench_page_path(name)
    assert page.is_file(), f"{page} missing"
    lines = page.read_text().splitlines()
    cmd = [ln for ln in lines if ln.startswith(REGENERATE_PREFIX)]
    assert len(cmd) == 1, f"{page.name}: need exactly one '{REGENERATE_PREFIX}`...`' line"
    m = re.fullmatch(re.escape(REGENERATE_PREFIX) + r"`([^`]+)`", cmd[0])
    assert m and "--docs" in m.group(1).split(), cmd[0]
    assert any(ln.startswith("Measured: ") and len(ln) > len("Measured: ") for ln in lines), page.name


def test_no_stray_bench_pages():
    assert {p.stem for p in DOCS_BENCH_DIR.glob("*.md")} == set(BENCH_PAGES)


def test_render_bench_page_fences_text_and_keeps_markdown_tables():
    md = "| a | b |\n|---|---|\n| 1 | 2 |"
    page = render_bench_page("T", "tool --docs", md, measured_on="2026-01-01 00:00 UTC; cpu count 2")
    assert md in page and "```" not in page
    assert f"{REGENERATE_PREFIX}`tool --docs`" in page.splitlines()
    text = "SNR  rmse\n 20  0.1"
    page = render_bench_page("T", "tool --docs", text, plot_links=["t/p.png"], notes="n", measured_on="m")
    assert f"```text\n{text}\n```" in page and "![p](t/p.png)" in page and page.rstrip().endswith("n")


@pytest.mark.parametrize("kw,field", [({"title": ""}, "title"), ({"command": " "}, "command"),
                                      ({"measured_on": "a\nb"}, "measured_on"), ({"table_text": "\n"}, "table_text")])
def test_render_bench_page_rejects_empty_fields(kw, field):
    args = {"title": "T", "command": "c --docs", "table_text": "x", "measured_on": "m"} | kw
    with pytest.raises(ValueError, match=field):
        render_bench_page(args.pop("title"), args.pop("command"), args.pop("table_text"), **args)


def test_write_bench_page_copies_plots_and_skips_missing(tmp_path):
    plot = tmp_path / "out" / "fig.png"
    plot.parent.mkdir()
    plot.write_bytes(b"\x89PNG fake")
    page = write_bench_page(tmp_path / "docs" / "bench" / "demo.md", "Demo", "demo --docs", "| a |\n|---|",
                            plots=[plot, tmp_path / "absent.png"], measured_on="m")
    assert (page.parent / "demo" / "fig.png").read_bytes() == b"\x89PNG fake"
    assert "![fig](demo/fig.png)" in page.read_text() and "absent" not in page.read_text()
    assert broken_links(page) == []


def test_command_line_and_measured_on():
    assert command_line("scripts/skyweave bench-sensing", ["--trials", "100"]) == \
        "scripts/skyweave bench-sensing --trials 100 --docs"
    assert command_line("p", ["--docs", "--out", "a b"]) == "p --docs --out 'a b'"
    # a --baseline checkout is named by its commit, never by a machine path
    here = command_line("p", ["--baseline", str(REPO_ROOT), "--uavs", "5"])
    named = (REPO_ROOT / ".git").exists()       # a clone names its commit; an unpacked tarball cannot
    assert here.startswith("p --baseline <checkout of " if named else "p --baseline <another checkout>")
    assert str(REPO_ROOT) not in here and here.endswith("--uavs 5 --docs")
    assert command_line("p", ["--baseline", "/nonexistent/tree"]) == "p --baseline <another checkout> --docs"
    s = measured_on_here(0.0)
    assert s.startswith("1970-01-01 00:00 UTC; cpu count ") and "load average (uptime) " in s
    with pytest.raises(ValueError, match="name"):
        bench_page_path("../x")


def test_benchmarks_take_docs_flag_default_off():
    import argparse

    from sitl.bench_sensing import _parser

    assert _parser().parse_args([]).docs is False and _parser().parse_args(["--docs"]).docs is True
    ap = argparse.ArgumentParser()
    add_docs_flag(ap)
    assert ap.parse_args([]).docs is False
