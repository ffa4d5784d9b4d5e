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
import json
import re
import sys
import time
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import layout, results
from apaa_jax.runs import rundir
from apaa_jax.config.cli import OneLineParser, fail
from apaa_jax.config import ConfigError, build_config, parse_overrides

LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = OneLineParser(prog="compare_variants.py", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="the task all variants train on")
    p.add_argument("--preset", default=None, help="preset of every variant, e.g. fast")
    p.add_argument("--set", dest="sets", nargs="+", default=[], metavar="KEY=VALUE",
                   help="overrides of every variant (as for python -m apaa_jax.train)")
    p.add_argument("--variant", nargs="+", action="append", required=True, metavar="LABEL [KEY=VALUE ...]",
                   help="a variant: its label, then its own overrides (repeat for each variant)")
    p.add_argument("--name", required=True, help="RUNS_ROOT/NAME and RESULTS_ROOT/bench/<date>-<card>/NAME")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop all variants at a checkpoint once this wall-clock budget would be passed")
    p.add_argument("--runs-root", type=Path, default=Path("runs/variants"))
    p.add_argument("--results-root", type=Path, default=layout.ROOT,
                   help="the results folder (default: results in the current directory)")
    args = p.parse_args(argv)
    labels = [v[0] for v in args.variant]
    for label in labels:
        if not LABEL.match(label):
            p.error(f"--variant: a label is a name like apaa-lr6e-4 (letters, digits, _ . + -); got {label!r}")
    if len(set(labels)) < len(labels):
        p.error(f"--variant: labels must differ; got {labels}")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error(f"--time-limit: must be positive; got {args.time_limit}")
    return args


def variant_configs(args: argparse.Namespace) -> list:
    """One ``TrainConfig`` per variant: preset, then the common ``--set`` (each variant takes the agent keys
    its algorithm reads), then the variant's own."""
    base = {"env": args.env, **({"preset": args.preset} if args.preset else {}), **parse_overrides(args.sets)}
    cfgs = []
    for label, *sets in args.variant:
        try:
            cfgs.append(build_config(parse_overrides(sets), shared=base))
        except ConfigError as err:
            raise ConfigError(f"variant {label}: {err}") from None
    return cfgs


def table(cells: dict[str, results.CellResult]) -> str:
    """Mean eval return of each variant (columns) at each evaluation (rows)."""
    labels = list(cells)
    width = max(12, *(len(label) + 2 for label in labels))
    steps = sorted({int(s) for c in cells.values() for s in c.env_steps})
    lines = ["env steps".rjust(12) + "".join(label.rjust(width) for label in labels)]
    for step in steps:
        row = f"{step:>12,}"
        for c in cells.values():
            hit = [i for i, s in enumerate(c.env_steps) if int(s) == step]
            row += (f"{c.eval_return[:, hit[0]].mean():>{width},.1f}" if hit else " " * (width - 1) + "-")
        lines.append(row)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        cfgs = variant_configs(args)
    except ConfigError as err:
        return fail(err, 2)
    from apaa_jax.runs.checkpoint import has_checkpoint
    from apaa_jax.runs.loop import NonFiniteError, train_cohort
    from apaa_jax.runs.resume import check_same_config, runs_in_dirs

    labels = [v[0] for v in args.variant]
    run_dirs = [args.runs_root / args.name / label for label in labels]
    resume = [has_checkpoint(d) for d in run_dirs]
    if any(resume) and not all(resume):
        return fail(f"--variant: all variants or none continue a checkpoint; these have one: "
                    f"{[label for label, r in zip(labels, resume) if r]} (use another --name)", 2)
    try:
        for label, cfg, d, r in zip(labels, cfgs, run_dirs, resume):
            if r:
                check_same_config(d, cfg, f"--variant {label}")
    except ConfigError as err:
        return fail(err, 2)
    cohort_cfgs, cohort_dirs = runs_in_dirs(cfgs, run_dirs, resume=all(resume))
    started, code = time.perf_counter(), 0
    try:
        done = train_cohort(cohort_cfgs, run_dirs=cohort_dirs, time_limit_s=args.time_limit)
        code = 0 if all(r.finished for r in done) else 75
    except ConfigError as err:
        return fail(err, 2)
    except NonFiniteError as err:
        code = fail(err, 3)
    device = results.device_name()
    folder = layout.bench_folder(args.results_root, card=layout.card_label(device)) / args.name
    cells = {}
    for label, run_dir in zip(labels, run_dirs):
        if rundir.read_metrics(run_dir):
            cells[label] = results.export_run(run_dir, folder / label, grid=args.name, device=device)
    print(table(cells))
    summary = dict(env=args.env, preset=args.preset, sets=args.sets, device=device, versions=results.package_versions(),
                   seconds=round(time.perf_counter() - started, 1),
                   variants={label: dict(overrides=sets, env_steps=cells[label].env_steps.tolist(),
                                         eval_return_mean=cells[label].eval_return.mean(axis=0).round(1).tolist(),
                                         wall_s=cells[label].wall_s.round(1).tolist())
                             for label, *sets in args.variant if label in cells})
    path = folder / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1))
    print(f"wrote {path}")
    return code


if __name__ == "__main__":
    sys.exit(main())
