"""Does APAA beat SAC? Per task a pilot picks the default regime on SAC-t, then five algorithms × 10
seeds train on it; every step fits a GPU command of a few minutes (``apaa_jax.analysis.answer`` says how).

    python experiments/answer.py --status
    python experiments/answer.py --next --time-limit 540 [--out DIR] [--work DIR]
    python experiments/answer.py --report
    python experiments/answer.py --untrained TASK

``--next`` runs the first task not done (in ``apaa_jax.analysis.answer.TASKS``' order): its pilot if none is
committed (each regime a fresh process given ``--budget-s`` from its launch; a regime already run with
the same budget, seeds and ``--set``, on this card, is kept, so a pilot may span commands), else the next command
of its grid (a cohort of every cell, continued from the checkpoints a previous ``--next`` left in
``--work`` on the same machine), and goes on with the following step while ``--time-limit`` leaves
room for it. It writes the compact results of what it ran into ``--out`` as it goes (per-seed
curves, the pilot's table, the grid's ``task.json``; no run directories): a GPU command that ends
leaves them complete. Copy them under ``results/`` (the same layout) and commit them.

``--report`` (CPU, seconds) regenerates from the committed results: each task's tables and figures
(``experiments/plot.py``'s) in ``results/answer/<task>/``, the pilot's table
``results/pilot/<task>/pilot.md``, ``results/summary.json`` with the done tasks' grids as its "default"
sources (and README's table and docs/results.md's opening rendered from it, as ``experiments/report.py``
renders them), and prints the verdict per task, the opening's sentence. ``--untrained TASK`` (CPU)
evaluates the grid's initial policies (seeds as the grid's, 10 episodes of the policy mean) and
records their return in the task's ``task.json``: the figure every cell must have learnt past.

A tiny version runs anywhere: ``--tasks pendulum --algos apaa,sac_t --seeds 2 --pilot-seeds 2
--budget-s 60 --set total_steps=4096 ...`` (the tests do this).
Exit codes: 0 the step(s) ran and nothing is left for this call, 2 bad input (nothing run or
written), 3 a run failed, 75 time ran out with work left (run ``--next`` again, on the same machine
to continue a grid).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from apaa_jax.agents import ALGORITHMS
from apaa_jax.analysis import answer as protocol
from apaa_jax.analysis import layout
from apaa_jax.config import ConfigError
from apaa_jax.config.cli import OneLineParser, fail
from apaa_jax.studies import answer
from apaa_jax.studies.spec import from_options


def _names(text: str) -> list[str]:
    return list(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="answer.py", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter,
                      epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--status", action="store_true", help="where each task stands")
    what.add_argument("--next", action="store_true", help="run the next step(s) of the answer")
    what.add_argument("--report", action="store_true", help="regenerate tables, figures and the verdict (CPU)")
    what.add_argument("--untrained", metavar="TASK", help="record the return of the grid's initial policies (CPU)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="wall-clock budget of --next, from its start (required with --next)")
    p.add_argument("--results-root", type=Path, default=layout.ROOT,
                   help="the committed results (read; default: results in the current directory)")
    p.add_argument("--out", type=Path, default=None, help="where --next writes its results (default: --results-root)")
    p.add_argument("--work", type=Path, default=Path("runs/answer"),
                   help="run directories and the state of a grid in progress (keep it on the machine between commands)")
    p.add_argument("--tasks", type=_names, default=list(protocol.TASKS), help="tasks, in the order they are done")
    p.add_argument("--algos", type=_names, default=list(protocol.ALGOS), help="the grid's algorithms")
    p.add_argument("--seeds", type=int, default=protocol.GRID_SEEDS, help="the grid's seeds per algorithm")
    p.add_argument("--pilot-algos", type=_names, default=list(protocol.PILOT_ALGOS))
    p.add_argument("--pilot-seeds", type=int, default=protocol.PILOT_SEEDS)
    p.add_argument("--regimes", type=_names, default=list(protocol.REGIMES), help="the pilot's candidate presets")
    p.add_argument("--budget-s", type=float, default=protocol.PILOT_BUDGET_S,
                   help="each pilot regime's seconds from its launch, compiles included")
    p.add_argument("--preset", default="", help="the grid's preset (default: the task's pilot winner)")
    p.add_argument("--pilot-only", action="store_true",
                   help="with --next: the pilots alone (each task's default regime), no grid")
    p.add_argument("--max-calls", type=int, default=protocol.MAX_CALLS, help="commands a task's grid may take")
    p.add_argument("--set", dest="sets", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="config overrides of every run (tiny test sizes); recorded in the results")
    # For the tests: ask each grid command to stop once this many epochs have logged (it stops at the end of the next).
    p.add_argument("--stop-after-epochs", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.next and args.time_limit is None:
        p.error("--time-limit: required with --next (seconds this command may take)")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error(f"--time-limit: must be positive; got {args.time_limit:g}")
    for name in ("seeds", "pilot_seeds", "max_calls"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}: must be at least 1; got {getattr(args, name)}")
    if args.budget_s <= 0:
        p.error(f"--budget-s: must be positive; got {args.budget_s:g}")
    for flag, names in (("--algos", args.algos), ("--pilot-algos", args.pilot_algos)):
        if unknown := [a for a in names if a not in ALGORITHMS]:
            p.error(f"{flag}: unknown {', '.join(unknown)}; allowed: {', '.join(ALGORITHMS)}")
    if protocol.REFERENCE not in args.pilot_algos:
        p.error(f"--pilot-algos: must hold {protocol.REFERENCE}, the algorithm the pilot chooses on")
    if protocol.REFERENCE not in args.algos:
        p.error(f"--algos: must hold {protocol.REFERENCE}, whose curve decides when a grid stops")
    args.out = args.out or args.results_root
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    spec = from_options(answer.AnswerSpec, args)
    try:
        if args.status:
            return answer.status(spec)
        if args.untrained:
            return answer.untrained(spec, args.untrained)
        if args.report:
            return answer.report(spec)
        return answer.next_steps(spec, args.time_limit)
    except ConfigError as err:
        return fail(err, answer.EXIT_CONFIG)


if __name__ == "__main__":
    sys.exit(main())
