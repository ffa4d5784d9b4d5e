"""Regenerate results/summary.json from the results it names, and the blocks README.md and docs/results.md
render from it (CPU, seconds):

    python experiments/report.py                 # recompute the summary from its sources, rewrite the blocks
    python experiments/report.py --render        # rewrite the blocks from the summary as it is
    python experiments/report.py --check         # change nothing; exit 1 if anything would change
    python experiments/report.py --source paper=results/grids/paper-squashed-hopper-2026-12-13 --source ...

Each ``--source PROTOCOL=PATH`` (a results folder written by experiments/run_grid.py, or a run directory,
by its path from the repository root) replaces the summary's list of sources; given none, the summary's
own list is used. APAA is compared with each baseline within one source, at the env steps both reached
(``apaa_jax.analysis.report.comparison_rows``; docs/results.md#method says how). Exit codes: 0 written (with
``--check``: nothing would change), 1 ``--check`` found a difference, 2 bad input (nothing written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import report
from apaa_jax.config.cli import OneLineParser

def _source(text: str) -> report.Source:
    protocol, sep, path = text.partition("=")
    if not sep or not protocol or not path:
        raise argparse.ArgumentTypeError(f"expected PROTOCOL=PATH; got {text!r}")
    return report.Source(protocol, path)


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="report.py", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", type=_source, action="append", default=None, metavar="PROTOCOL=PATH",
                   help="a results folder or run directory of one protocol (repeat; replaces the summary's sources)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--render", action="store_true", help="only rewrite the documents' blocks from the summary")
    mode.add_argument("--check", action="store_true", help="write nothing; exit 1 if the summary or a block would change")
    p.add_argument("--root", type=Path, default=Path("."),
                   help="the repository root, whose results/summary.json and documents are read and written "
                        "(default: the current directory)")
    args = p.parse_args(argv)
    if args.render and args.source:
        p.error("--render: renders the summary as it is; --source recomputes it (give one or the other)")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        files = report.updated_files(args.root, args.source, recompute=not args.render)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.check:
        changed = report.differing(files)
        print("\n".join(f"would change {p}" for p in changed) or "summary and documents are up to date")
        return 1 if changed else 0
    changed = report.write_files(files)
    print("wrote " + (", ".join(str(p) for p in changed) or "nothing (all up to date)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
