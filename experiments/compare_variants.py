"""Train config variants of one task side by side in one program and compare their learning per env step:

    python experiments/compare_variants.py --env humanoid --preset fast --time-limit 400 --name lr-2026-12 \\
        --variant apaa algo=apaa \\
        --variant apaa-lr6e-4 algo=apaa agent.actor_lr=6e-4 agent.critic_lr=6e-4 \\
        --variant sac_t-brax algo=sac_t agent.target_entropy=-17 agent.exploration_noise_std=0

The variants are the members of one cohort (``apaa_jax.runs.loop.train_cohort``): their envs take one
vectorised step and each variant its own updates, so all reach the same env steps in the same
call and the comparison is per env step, not per second (each runs at about 1/n of its speed
alone; on the MJX tasks a variant's run is its run alone only up to float rounding, which
a chaotic task grows, so the same variant in a cohort of another size is like another seed:
``apaa_jax.training.cohort``). Each variant is a normal run directory ``RUNS_ROOT/NAME/<label>/`` (resumable: the same
command continues them) and is exported to ``RESULTS_ROOT/bench/<date>-<card>/NAME/<label>/<env>-<algo>.json``
(``apaa_jax.analysis.results``, so ``experiments/plot.py`` reads one folder per variant; the day and the card
of the export, ``apaa_jax.analysis.layout.bench_folder``). At the end a table prints each variant's mean
eval return at every evaluation and ``summary.json`` beside the variants' folders records it with the
overrides and the device.

Exit codes: 0 all done, 2 bad input (nothing run or written), 3 a non-finite value stopped them,
75 stopped by the time limit at a checkpoint (rerun to continue).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import layout
from apaa_jax.config.cli import OneLineParser
from apaa_jax.studies import variants
from apaa_jax.studies.spec import from_options

LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="compare_variants.py", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="the task all variants train on")
    p.add_argument("--preset", default=None, help="preset of every variant, e.g. fast")
    p.add_argument("--set", dest="sets", nargs="+", default=[], metavar="KEY=VALUE",
                   help="overrides of every variant (as for python -m apaa_jax.train)")
    p.add_argument("--variant", dest="variants", nargs="+", action="append", required=True,
                   metavar="LABEL [KEY=VALUE ...]",
                   help="a variant: its label, then its own overrides (repeat for each variant)")
    p.add_argument("--name", required=True, help="RUNS_ROOT/NAME and RESULTS_ROOT/bench/<date>-<card>/NAME")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop all variants at a checkpoint once this wall-clock budget would be passed")
    p.add_argument("--runs-root", type=Path, default=Path("runs/variants"))
    p.add_argument("--results-root", type=Path, default=layout.ROOT,
                   help="the results folder (default: results in the current directory)")
    args = p.parse_args(argv)
    labels = [v[0] for v in args.variants]
    for label in labels:
        if not LABEL.match(label):
            p.error(f"--variant: a label is a name like apaa-lr6e-4 (letters, digits, _ . + -); got {label!r}")
    if len(set(labels)) < len(labels):
        p.error(f"--variant: labels must differ; got {labels}")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error(f"--time-limit: must be positive; got {args.time_limit}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    return variants.compare(from_options(variants.VariantsSpec, args))


if __name__ == "__main__":
    sys.exit(main())
