"""``skyweave bench-fusion`` with the ``--docs`` switch of the other benchmarks.

The fusion benchmark itself (:mod:`companion.fusion.bench`) is pure companion code, and
``companion`` never imports ``sitl``, so the page writer (:mod:`sitl.docs_page`) is wired here: this
shell strips ``--docs``, runs :func:`companion.fusion.bench.main` with the remaining arguments and,
when the run succeeded and ``--docs`` was given, rewrites ``docs/bench/fusion.md`` from the
``bench_fusion.txt`` and ``bench_fusion.png`` the benchmark wrote into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.fusion import bench as fusion_bench
from sitl.docs_page import DOCS_FLAG, DOCS_FLAG_HELP, REPO_ROOT, bench_page_path, command_line, write_bench_page

DEFAULT_OUT = REPO_ROOT / "out" / "bench_fusion"   # the default of companion.fusion.bench's --out


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    docs = DOCS_FLAG in args
    rest = [a for a in args if a != DOCS_FLAG]
    if "-h" in rest or "--help" in rest:
        print(f"{DOCS_FLAG}: {DOCS_FLAG_HELP}\n")
    rc = fusion_bench.main(rest)
    if docs and rc == 0:
        out_ap = argparse.ArgumentParser(add_help=False)
        out_ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
        out = out_ap.parse_known_args(rest)[0].out
        write_bench_page(bench_page_path("fusion"), "Fusion benchmark: TWLS vs the formation CRLB, VFEO, latency",
                         command_line("scripts/skyweave bench-fusion", args),
                         (out / "bench_fusion.txt").read_text(), plots=[out / "bench_fusion.png"])
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
