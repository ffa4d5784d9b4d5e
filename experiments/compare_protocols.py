"""Compare one pair of algorithms across protocols at the same env steps (CPU, seconds):

    python experiments/compare_protocols.py --env hopper \
        --protocol paper=results/grids/paper-hopper-2026-12-22 \
        --protocol throughput=results/grids/throughput-hopper-2026-12-22 --out results/grids/paper-hopper-2026-12-22

Each ``--protocol LABEL=RESULTS_DIR`` is a results folder written by experiments/run_grid.py. Every
cell of ``--reference`` and ``--baseline`` on ``--env`` is cut at ``--at`` env steps per seed (by
default the largest env step at which every one of them has an evaluation) and the table of
``apaa_jax.analysis.stats.protocol_table`` is written as ``protocols_<env>.md`` and ``.json`` into ``--out``
(default: the first protocol's folder). docs/results.md#method says how the statistics are made.
Exit codes: 0 written, 2 bad input (a folder without the cells, a bad option).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import plots, results, stats
from apaa_jax.config.cli import OneLineParser, add_statistics_options, check_statistics_options


def _protocol(text: str) -> tuple[str, Path]:
    name, sep, folder = text.partition("=")
    if not sep or not name or not folder:
        raise argparse.ArgumentTypeError(f"expected LABEL=RESULTS_DIR; got {text!r}")
    return name, Path(folder)


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="compare_protocols.py", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--protocol", type=_protocol, action="append", required=True, metavar="LABEL=RESULTS_DIR",
                   help="a protocol's label and its results folder (at least two)")
    p.add_argument("--env", required=True, help="the task, e.g. hopper")
    p.add_argument("--reference", default="apaa", help="the algorithm compared (default: apaa)")
    p.add_argument("--baseline", default="sac_t", help="the algorithm it is compared with (default: sac_t)")
    p.add_argument("--at", type=float, default=None, metavar="ENV_STEPS",
                   help="env steps per seed to cut every cell at (default: the largest evaluation they all share)")
    p.add_argument("--out", type=Path, default=None, help="where to write (default: the first protocol's folder)")
    add_statistics_options(p)
    args = p.parse_args(argv)
    labels = [name for name, _ in args.protocol]
    if len(labels) < 2 or len(set(labels)) < len(labels):
        p.error(f"--protocol: give at least two, each with its own label; got {', '.join(labels)}")
    check_statistics_options(p, args)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        protocols = {name: results.load_results(folder) for name, folder in args.protocol}
        table = stats.protocol_table(protocols, args.env, reference=args.reference, baseline=args.baseline,
                                     at=args.at, k=args.final_k, level=args.level, n_boot=args.boot, seed=args.seed)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = args.out or args.protocol[0][1]
    out.mkdir(parents=True, exist_ok=True)
    table["sources"] = {name: str(folder) for name, folder in args.protocol}
    text = plots.protocol_markdown(table)
    (out / f"protocols_{args.env}.md").write_text(text)
    (out / f"protocols_{args.env}.json").write_text(json.dumps(table, indent=1) + "\n")
    print(text, end="")
    print(f"wrote {out / f'protocols_{args.env}.md'}, {out / f'protocols_{args.env}.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
