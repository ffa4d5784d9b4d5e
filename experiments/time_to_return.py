"""Wall-clock to reach evaluation returns: our algorithms with a preset (``--preset``) beside Brax's SAC and PPO.

Each run is a fresh subprocess given ``--budget-s`` seconds from its launch (imports, env
build and compiles included); every evaluation is recorded as (wall seconds, env steps,
return; for ours also the metrics row's learner figures: value bias, Γ, Λ, losses, α), and
the table gives, per threshold, the first wall time at which the evaluation return reached it.
Ours run through ``apaa_jax.runs.loop.train(..., time_limit_s=)`` (``--preset``, by default the library's
default, one seed);
Brax's through its own ``train`` functions with the settings of its notebooks (SAC:
``benchmarks/peer_brax_sac.py``'s; PPO: the humanoid settings of Brax's training notebook),
stopped from their progress callback once the budget is spent: that callback comes only at an
evaluation, so a Brax run ends at its first evaluation past the budget, which can be minutes later.
``--grace-s`` bounds that: a run still going ``--grace-s`` seconds past its budget is killed, and
its row keeps the evaluations it had printed, marked ``cut_off`` (every run then takes at most
budget + grace, so a call of N runs can be planned to fit a time limit). Brax's env gets the same MJX
line-search cap as ours (``ls_iterations`` of our runs' preset, or of ``--set``), so every run
steps the same physics at the same cost.

    python experiments/time_to_return.py --envs humanoid --runs apaa sac_t td3 brax_sac \
        --preset throughput --budget-s 600 --thresholds 1000 4000 8000 --out ttr.json

``--seeds N`` launches each run N times (seeds 0 to N-1, each a fresh process given the whole budget)
and adds a ``summary`` per task and run: per threshold the median first time over the seeds that
reached it, its range, and how many seeds reached it (``seed_summary``), printed as a table at the end.

The JSON holds every run's points, the card and the package versions (read in the runs' own
processes, so that this parent never takes the GPU) and the code's ``git`` commit; ``--plot ttr.json`` draws it as
``ttr.png`` (return against wall-clock, ``apaa_jax.analysis.plots.time_to_return_figure``), on a CPU.
Runs of one task measured in several calls are drawn together from their files, with no merged
copy: ``--plot a.json b.json --envs hopper --png ttr_hopper.png`` (``--envs`` keeps those tasks).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from apaa_jax.studies import time_to_return
from apaa_jax.studies.spec import from_options


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=None,
                        help="tasks to run (default humanoid); with --plot, the tasks to draw (default all)")
    parser.add_argument("--runs", nargs="+", default=list(time_to_return.RUNS), choices=time_to_return.RUNS)
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--seeds", type=int, default=1,
                        help="independent launches of each run, seeds 0 to N-1, each a fresh process with its own budget; "
                             "the summary gives each threshold's median time and range over them")
    parser.add_argument("--thresholds", type=float, nargs="+", default=[1000, 4000, 8000])
    parser.add_argument("--preset", default="", help="our runs' preset (default: the library's default, "
                                                     "apaa_jax.config.DEFAULT_PRESET)")
    parser.add_argument("--set", dest="sets", nargs="*", default=[], metavar="SET",
                        help="extra key=value overrides for our runs")
    parser.add_argument("--brax-eval-every", type=int, default=500_000, metavar="STEPS",
                        help="env steps between Brax's evaluations (default 500,000: its notebooks' 200 over 100M); "
                             "a short budget needs fewer to see more than its first")
    parser.add_argument("--grace-s", type=float, default=120.0,
                        help="kill a run this long past its budget, keeping the evaluations it printed "
                             "(Brax's runs stop only at an evaluation); a negative value: never")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--plot", nargs="+", default=[], metavar="JSON",
                        help="draw --out files (several: runs of one task from several calls) as a PNG, and exit")
    parser.add_argument("--png", default="", help="where --plot writes (default: beside its first file)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds: must be at least 1; got {args.seeds}")
    if args.plot:
        png = Path(args.png) if args.png else None
        print(f"wrote {time_to_return.plot([Path(p) for p in args.plot], args.thresholds, args.envs, png)}")
        return
    args.envs = args.envs or ["humanoid"]
    time_to_return.measure(from_options(time_to_return.TimeToReturnSpec, args), command=[sys.argv[0], *argv])


if __name__ == "__main__":
    main()
