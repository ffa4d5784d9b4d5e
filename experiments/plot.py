"""Regenerate the comparison figures and table from a results folder (CPU, seconds):

    python experiments/plot.py results/grids/paper-2026-12 [--out DIR]

Writes into the folder (or ``--out``): ``fig2_learning_curves.png`` (return against env steps,
every algorithm, one panel per env), ``fig3_apaa_vs_sac_t.png``, ``fig5_value_bias.png``
(mean Q − discounted return-to-go, zero marked) and ``fig5_value_bias_soft.png`` (against the
soft return, where logged), each with a CSV of the plotted means and intervals;
``table_returns.csv`` / ``.md`` (final return and normalised AUC, means with bootstrap
intervals, APAA's difference from each baseline, Welch's p); ``table_iqm.csv`` / ``.md`` (the
same as interquartile means with stratified bootstrap intervals and Holm-adjusted permutation
p-values, at matched env steps and at matched wall-clock); ``fig_profiles.png`` / ``.csv``
(performance profiles over the envs) and ``fig_mechanism.png`` (APAA's Γ, Λ, k_t, critic gap and
value bias per seed, where its update metrics were exported). docs/results.md#method says how.
Exit codes: 0 written, 2 bad input (no results folder, no cells, a bad option).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import plots, results
from apaa_jax.config.cli import OneLineParser, add_statistics_options, check_statistics_options


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="plot.py", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results_dir", type=Path, help="a results folder written by experiments/run_grid.py")
    p.add_argument("--out", type=Path, default=None, help="where to write (default: the results folder)")
    add_statistics_options(p)
    p.add_argument("--band-boot", type=int, default=2_000, help="bootstrap resamples of the curves' bands")
    p.add_argument("--smooth", type=int, default=None, metavar="EVALS",
                   help="trailing moving average of each seed's curve over EVALS evaluations in the figures "
                        "(default: about 100 points per curve; 1 = raw); the table uses the raw evaluations")
    args = p.parse_args(argv)
    check_statistics_options(p, args, "band_boot", "smooth")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        cells = results.load_results(args.results_dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(results.overview(cells))
    written = plots.write_figures(cells, args.out or args.results_dir, k=args.final_k, level=args.level,
                                  n_boot=args.boot, band_boot=args.band_boot, smooth=args.smooth, seed=args.seed)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
