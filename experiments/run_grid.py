"""Run the paper's comparison grid: envs × algorithms, every cell one run with all its seeds vmapped.

    python experiments/run_grid.py --envs hopper,walker2d --algos apaa,sac --seeds 10 --preset paper \\
        --set total_steps=50000 --name paper-2026-12 [--time-limit 500] [--parallel 2]

Each cell (env, algo) trains in ``RUNS_ROOT/NAME/<env>-<algo>/`` (a normal run directory) and is
exported to ``RESULTS_ROOT/grids/NAME/<env>-<algo>.json`` and ``.csv`` (``apaa_jax.analysis.results``;
``apaa_jax.analysis.layout``) after it
ends, also when it stops early. Every cell is resumable, so rerunning the same command continues
an interrupted grid where it was:

* done (its last metrics row is at the final env step): skipped; exported again only if its
  results file is missing or older than the run;
* started (a complete checkpoint exists): continued from it (``resume=``; raising
  ``total_steps`` with ``--set`` trains longer, any other change is refused);
* otherwise: started afresh (a directory without a checkpoint is overwritten).

``--time-limit S`` bounds the whole invocation (from the start of ``main``, compiles included):
each cell gets what is left, starts no epoch that its last epoch's duration says would end past
it, saves a checkpoint and stops, so leave a margin of one checkpoint save (and the imports, ~5 s)
below a hard limit; a first epoch (compile included) longer than the limit still runs to its end,
so a cell (or cohort) is not started once the time left is shorter than the longest first epoch
of the cells this invocation ran before it.
Cells start in order as workers free up, so with fewer workers than cells the first ones spend the
limit and the rest may get none: to advance every cell in one invocation, give ``--parallel`` the
number of cells.
``--parallel K`` trains up to K cells at once in worker processes (``apaa_jax.studies.grid``, one cell each),
each given 1/K of the device memory (``XLA_PYTHON_CLIENT_MEM_FRACTION``), each logging to
``RUNS_ROOT/NAME/logs/<env>-<algo>.log``. On a host with several GPUs, ``--gpus 0,1,2,3`` pins
the workers to those GPUs round robin, each worker seeing only its own (``CUDA_VISIBLE_DEVICES``)
and sharing it with the ceil(K / #GPUs) workers on it; without it every worker sees every GPU
and spreads its seeds over all of them (``devices``), which needs a multiple of their number.
``--cohort`` trains the unfinished cells of each env together in one program
(``apaa_jax.runs.loop.train_cohort``): their envs take one vectorised step per iteration and each cell
its own updates, so at 1 env per seed, where the MJX step is most of an iteration, a cell costs
about its update instead of a whole iteration. Each cell's run directory, results and resume are
as without it. Cells of one env are grouped only if all are new or all continue a checkpoint
(a mixed group runs cell by cell); one device, so not with ``--parallel`` above 1.

Exit codes: 0 every cell done, 2 bad input (nothing run or written), 3 a cell failed (a NaN/Inf,
a crash; the others still ran), 75 cells left unfinished by the time limit (rerun to continue),
75 also when stopped by SIGTERM or SIGINT: each running cell stops at its next epoch boundary with a
checkpoint (the signal is passed on to the --parallel workers, which run in sessions of their own so
that only this process hears a terminal's Ctrl-C) and no further cell starts; signals of one kind
within a second of the first are that same request (GNU timeout and batch systems send bursts), and a
later one stops them at once, each keeping its newest complete checkpoint. Rerun the same command to
continue.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from apaa_jax.agents import ALGORITHMS
from apaa_jax.analysis import layout
from apaa_jax.config.cli import OneLineParser
from apaa_jax.studies import grid
from apaa_jax.studies.spec import from_options


def _names(text: str) -> list[str]:
    return list(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))


def _gpu_ids(text: str) -> list[int]:
    ids = _names(text)
    if not ids or not all(i.isdigit() for i in ids):
        raise argparse.ArgumentTypeError(f"comma-separated GPU ids (0, 1, ...) are needed; got {text!r}")
    return [int(i) for i in ids]


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="run_grid.py", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter,
                      epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    p.add_argument("--envs", type=_names, required=True, help="comma-separated envs, e.g. hopper,walker2d")
    p.add_argument("--algos", type=_names, default=list(ALGORITHMS),
                   help=f"comma-separated algorithms (default: all of {','.join(ALGORITHMS)})")
    p.add_argument("--seeds", type=int, default=None, help="num_seeds of every cell (default: the preset's)")
    p.add_argument("--preset", default="", help="preset of every cell, e.g. paper (default: the library's, fast)")
    p.add_argument("--set", dest="sets", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="config overrides of every cell (as for python -m apaa_jax.train)")
    p.add_argument("--name", required=True, help="the grid's name: RUNS_ROOT/NAME and RESULTS_ROOT/grids/NAME")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="wall-clock budget of this invocation; cells stop at a checkpoint (rerun to continue)")
    p.add_argument("--parallel", type=int, default=1, metavar="K", help="cells trained at once (subprocesses)")
    p.add_argument("--gpus", type=_gpu_ids, default=None, metavar="IDS",
                   help="comma-separated GPU ids: pin the --parallel workers to them, round robin, one GPU each")
    p.add_argument("--runs-root", type=Path, default=Path("runs/grid"))
    p.add_argument("--results-root", type=Path, default=layout.ROOT,
                   help="the results folder; the grid's results go to its grids/NAME (default: results in the "
                        "current directory)")
    p.add_argument("--only", action="append", default=[], metavar="ENV:ALGO",
                   help="run only these cells of the grid (repeatable)")
    p.add_argument("--status", action="store_true", help="print every cell's state and exit")
    p.add_argument("--cohort", action="store_true",
                   help="train the cells of each env together, one env step for all (apaa_jax.training.cohort)")
    args = p.parse_args(argv)
    if args.parallel < 1:
        p.error(f"--parallel: must be at least 1; got {args.parallel}")
    if args.cohort and args.parallel > 1:
        p.error(f"--cohort: trains on one device in this process; use it with --parallel 1 (got {args.parallel})")
    if args.gpus is not None and (args.cohort or args.parallel < 2):
        p.error("--gpus: pins the --parallel workers to GPUs; use it with --parallel 2 or more and without --cohort")
    if args.gpus is not None and any(s.split("=", 1)[0].strip() == "devices" for s in args.sets):
        p.error("--gpus: each worker sees one GPU; drop --set devices=...")
    visible = grid.visible_gpus(os.environ)
    if args.gpus is not None and visible is not None and max(args.gpus) >= len(visible):
        p.error(f"--gpus: CUDA_VISIBLE_DEVICES={','.join(visible)} makes ids 0 to {len(visible) - 1} visible; "
                f"got {','.join(map(str, args.gpus))}")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error(f"--time-limit: must be positive; got {args.time_limit}")
    if not args.name or "/" in args.name or args.name.startswith("."):
        p.error(f"--name: a plain folder name is needed; got {args.name!r}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    started = time.time()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    spec = from_options(grid.GridSpec, args)
    if args.status:
        return grid.status(spec)
    deadline = None if args.time_limit is None else started + args.time_limit
    return grid.run(spec, deadline, started=started, command=[sys.argv[0], *argv])


if __name__ == "__main__":
    sys.exit(main())
