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
``results/pilot/<task>/pilot.md``, and prints the verdict per task. ``--untrained TASK`` (CPU)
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
import dataclasses
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import answer, layout, plots, results
from apaa_jax.runs import signals
from apaa_jax.agents import ALGORITHMS
from apaa_jax.config.cli import OneLineParser
from apaa_jax.config import ConfigError, build_config, parse_overrides

EXIT_DONE, EXIT_CONFIG, EXIT_FAILED, EXIT_UNFINISHED = 0, 2, 3, 75
PILOT_GRACE_S = 90.0  # past its budget a pilot regime still saves, exports and exits; killed after this
SAVE_MARGIN_S = 45.0  # kept free below --time-limit for the grid's checkpoint save and export
MIN_GRID_CALL_S = 120.0  # a grid command is not started with less time than this left
UNBOUNDED_STEPS = 1 << 30  # the grid's total_steps: its stop rule ends it (apaa_jax.analysis.answer)
OWN_KEYS = ("env", "algo", "preset", "num_seeds", "run_dir", "resume", "overwrite")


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
    what.add_argument("--pilot-child", metavar="TASK", help=argparse.SUPPRESS)  # one regime of a pilot
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="wall-clock budget of --next, from its start (required with --next)")
    p.add_argument("--results-root", type=Path, default=layout.ROOT,
                   help="the committed results (read; default: results in the current directory)")
    p.add_argument("--out", type=Path, default=None, help="where --next writes its results (default: --results-root)")
    p.add_argument("--work", type=Path, default=Path("runs/answer"),
                   help="run directories and the state of a grid in progress (keep it on the machine between commands)")
    p.add_argument("--tasks", type=_names, default=list(answer.TASKS), help="tasks, in the order they are done")
    p.add_argument("--algos", type=_names, default=list(answer.ALGOS), help="the grid's algorithms")
    p.add_argument("--seeds", type=int, default=answer.GRID_SEEDS, help="the grid's seeds per algorithm")
    p.add_argument("--pilot-algos", type=_names, default=list(answer.PILOT_ALGOS))
    p.add_argument("--pilot-seeds", type=int, default=answer.PILOT_SEEDS)
    p.add_argument("--regimes", type=_names, default=list(answer.REGIMES), help="the pilot's candidate presets")
    p.add_argument("--budget-s", type=float, default=answer.PILOT_BUDGET_S,
                   help="each pilot regime's seconds from its launch, compiles included")
    p.add_argument("--preset", default="", help="the grid's preset (default: the task's pilot winner)")
    p.add_argument("--pilot-only", action="store_true",
                   help="with --next: the pilots alone (each task's default regime), no grid")
    p.add_argument("--max-calls", type=int, default=answer.MAX_CALLS, help="commands a task's grid may take")
    p.add_argument("--set", dest="sets", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="config overrides of every run (tiny test sizes); recorded in the results")
    p.add_argument("--regime", default="", help=argparse.SUPPRESS)
    p.add_argument("--same-card", default="", help=argparse.SUPPRESS)  # the card of the pilot's other arms
    p.add_argument("--launched", type=float, default=None, help=argparse.SUPPRESS)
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
    if answer.REFERENCE not in args.pilot_algos:
        p.error(f"--pilot-algos: must hold {answer.REFERENCE}, the algorithm the pilot chooses on")
    if answer.REFERENCE not in args.algos:
        p.error(f"--algos: must hold {answer.REFERENCE}, whose curve decides when a grid stops")
    args.out = args.out or args.results_root
    return args


# --------------------------------------------------------------------------- configs


def _overrides(args: argparse.Namespace) -> dict[str, str]:
    sets = parse_overrides(args.sets)
    for key in sets:
        if key in OWN_KEYS:
            raise ConfigError(f"{key}: set by answer.py, not by --set")
    return sets


def pilot_configs(args: argparse.Namespace, task: str, regime: str):
    """The pilot's configs of ``regime`` on ``task``: one per pilot algorithm, unbounded in steps (the
    budget ends them), no checkpoint but the last (without buffers)."""
    shared = dict(preset=regime, num_seeds=str(args.pilot_seeds), total_steps=str(UNBOUNDED_STEPS),
                  eval_every=str(answer.PILOT_EVAL_EVERY.get(regime, 0) or ""), checkpoint_every="0",
                  checkpoint_buffer="false", tensorboard="false")
    shared = {k: v for k, v in shared.items() if v} | _overrides(args)
    return [build_config({"env": task, "algo": algo}, shared=shared) for algo in args.pilot_algos]


def grid_configs(args: argparse.Namespace, task: str, preset: str):
    """The grid's configs on ``task``: the task's defaults under ``preset`` for every algorithm, the
    grid's seeds and evaluation period, the buffer-state value bias at every evaluation (the paper's
    Fig. 5), unbounded in steps (its stop rule ends it), a checkpoint only when a command ends."""
    shared = dict(preset=preset, num_seeds=str(args.seeds), total_steps=str(UNBOUNDED_STEPS),
                  eval_every=str(answer.GRID_EVAL_EVERY.get(preset, 0) or ""), checkpoint_every="0",
                  buffer_bias="true", tensorboard="false")
    shared = {k: v for k, v in shared.items() if v} | _overrides(args)
    return [build_config({"env": task, "algo": algo}, shared=shared) for algo in args.algos]


# --------------------------------------------------------------------------- the pilot


def pilot_child(args: argparse.Namespace) -> int:
    """One regime of a pilot, in a fresh process launched at ``args.launched``: its cohort trained
    until ``--budget-s`` from that launch, each cell exported with its evaluations' times from launch."""
    from apaa_jax.runs.loop import train_cohort

    task, regime = args.pilot_child, args.regime
    if args.same_card and results.device_name() != args.same_card:
        print(f"[{task}] pilot: {regime} not run: this machine's card is {results.device_name()}, the pilot's "
              f"other arms ran on {args.same_card}; one pilot's arms run on one card", file=sys.stderr)
        return EXIT_CONFIG
    cfgs = pilot_configs(args, task, regime)
    runs = args.work / "runs" / "pilot" / task / regime
    run_dirs = [runs / f"{task}-{cfg.algo}" for cfg in cfgs]
    for d in run_dirs:
        shutil.rmtree(d, ignore_errors=True)  # a pilot always starts afresh
    walls: dict[str, list[float]] = {cfg.algo: [] for cfg in cfgs}

    def recorder(algo):
        return lambda row: walls[algo].append(round(time.time() - args.launched, 3))

    budget_left = args.budget_s - (time.time() - args.launched)
    train_cohort(cfgs, run_dirs=run_dirs, time_limit_s=budget_left, on_epoch=[recorder(c.algo) for c in cfgs])
    folder = answer.pilot_folder(args.work / "results", task) / regime
    device = results.device_name()
    for d in run_dirs:
        results.export_run(d, folder, grid=f"pilot-{task}-{regime}", device=device)
    answer.write_json(folder / "launch.json", dict(launch_wall_s=walls, budget_s=args.budget_s, set=args.sets))
    return EXIT_DONE


def _arm_device(folder: Path) -> str:
    """The card an arm ran on (its cells', one program's)."""
    return results.load_results(folder)[0].device


def run_pilot(args: argparse.Namespace, task: str, deadline: float) -> int:
    """Each regime of ``task``'s pilot not yet run (an arm: ``answer.pilot_arm``) while the time lasts,
    then, once every arm is there, the pilot's table and winner (``pilot.json``)."""
    roots = [args.work / "results", args.results_root]
    folder = answer.pilot_folder(args.work / "results", task)
    asked = dict(budget_s=args.budget_s, algos=args.pilot_algos, seeds=args.pilot_seeds, sets=args.sets)
    kept = {r: answer.pilot_arm(roots, task, r, **asked) for r in args.regimes}
    todo = [r for r in args.regimes if kept[r] is None]
    per_arm = args.budget_s + PILOT_GRACE_S / 3
    if todo and deadline - time.time() < per_arm:
        print(f"[{task}] pilot: an arm needs about {per_arm:,.0f} s, {deadline - time.time():,.0f} s left; "
              f"{', '.join(todo)} not started")
        return EXIT_UNFINISHED
    cards = {}
    for regime, src in kept.items():
        if src is not None:
            if src.resolve() != (folder / regime).resolve():
                shutil.copytree(src, folder / regime, dirs_exist_ok=True)
            cards[regime] = _arm_device(folder / regime)
            print(f"[{task}] pilot: {regime} kept from {src} ({cards[regime]})")
    if len(set(cards.values())) > 1:
        print(f"[{task}] pilot: its arms ran on different cards ({cards}); remove all but one card's arms "
              f"from {', '.join(str(r) for r in roots)} and run --next again", file=sys.stderr)
        return EXIT_CONFIG
    for regime in todo:
        if deadline - time.time() < per_arm:
            print(f"[{task}] pilot: {', '.join(todo[todo.index(regime):])} left for another command "
                  f"(about {per_arm:,.0f} s each, {deadline - time.time():,.0f} s left)")
            return EXIT_UNFINISHED
        shutil.rmtree(folder / regime, ignore_errors=True)
        launched = time.time()
        cmd = [sys.executable, str(Path(__file__).resolve()), "--pilot-child", task, "--regime", regime,
               "--launched", repr(launched), "--budget-s", repr(args.budget_s), "--work", str(args.work),
               "--pilot-seeds", str(args.pilot_seeds), "--pilot-algos", ",".join(args.pilot_algos)]
        cmd += ["--same-card", next(iter(cards.values()))] if cards else []
        cmd += ["--set", *args.sets] if args.sets else []
        print(f"[{task}] pilot: {regime}, {','.join(args.pilot_algos)} x {args.pilot_seeds} seeds, "
              f"{args.budget_s:g} s from launch", flush=True)
        try:
            code = subprocess.run(cmd, timeout=args.budget_s + PILOT_GRACE_S).returncode
        except subprocess.TimeoutExpired:
            code = "killed past its budget"
        if code == EXIT_CONFIG:
            return EXIT_CONFIG
        if code != 0:
            print(f"[{task}] pilot: {regime} failed ({code}); the pilot is incomplete", file=sys.stderr)
            return EXIT_FAILED
        cards[regime] = _arm_device(folder / regime)
    cells, walls = {}, {}
    for regime in args.regimes:
        cells[regime] = results.load_results(folder / regime)
        walls[regime] = answer.read_json(folder / regime / "launch.json")["launch_wall_s"]
    rows = answer.pilot_rows(cells, walls, args.budget_s)
    winner = answer.pilot_winner(rows)
    first = next(iter(cells.values()))[0]
    answer.write_json(folder / "pilot.json", dict(
        task=task, budget_s=args.budget_s, regimes=args.regimes, algos=args.pilot_algos, seeds=args.pilot_seeds,
        reference=answer.REFERENCE, winner=winner, rows=rows, launch_wall_s=walls, set=args.sets,
        device=first.device, versions=first.versions, git=first.git, date=time.strftime("%Y-%m-%d")))
    (folder / "pilot.md").write_text(plots.pilot_markdown(answer.read_json(folder / "pilot.json")))
    print(f"[{task}] pilot: {winner} wins on {answer.REFERENCE}")
    print(plots.pilot_markdown(answer.read_json(folder / "pilot.json")))
    return EXIT_DONE


# --------------------------------------------------------------------------- the grid


def run_grid_command(args: argparse.Namespace, task: str, preset: str, deadline: float) -> int:
    """One command of ``task``'s grid: every cell as one cohort, continued from the checkpoints of the
    previous command if ``--work`` holds them, until SAC-t flattens or the time is up; then the cells'
    results and ``task.json``."""
    from apaa_jax.runs.checkpoint import has_checkpoint
    from apaa_jax.runs.loop import NonFiniteError, train_cohort
    from apaa_jax.runs.resume import runs_in_dirs

    folder = answer.answer_folder(args.work / "results", task)
    state = answer.read_json(folder / "task.json") or {}
    calls = list(state.get("calls", []))
    if len(calls) >= args.max_calls:
        return EXIT_DONE
    left = deadline - time.time() - SAVE_MARGIN_S
    if left < MIN_GRID_CALL_S:
        print(f"[{task}] grid: {left + SAVE_MARGIN_S:,.0f} s left, not enough for a command; not started")
        return EXIT_UNFINISHED
    cfgs = grid_configs(args, task, preset)
    run_dirs = [args.work / "runs" / "answer" / task / f"{task}-{cfg.algo}" for cfg in cfgs]
    saved = [has_checkpoint(d) for d in run_dirs]
    if calls and not all(saved):
        raise ConfigError(f"--work: {task}'s grid ran {len(calls)} command(s) but its checkpoints are not all in "
                          f"{args.work} (a new machine?); remove {folder / 'task.json'} to start it again")
    for d in run_dirs if not calls else []:
        shutil.rmtree(d, ignore_errors=True)
    cfgs, dirs = runs_in_dirs(cfgs, run_dirs, resume=bool(calls))
    reference = args.algos.index(answer.REFERENCE)

    epochs = []

    def watch_reference(row):
        epochs.append(row["env_steps"])
        if answer.flattened(answer.iqm_curve(results.read_run_curves(run_dirs[reference]).eval_return)):
            signals.request_stop()  # the cohort stops after this epoch, with a checkpoint
        elif args.stop_after_epochs is not None and len(epochs) >= args.stop_after_epochs:
            signals.request_stop()

    from apaa_jax.runs.compile_cache import enable_persistent_cache

    enable_persistent_cache()  # the next command on this machine loads the cohort's programs instead of compiling them
    print(f"[{task}] grid: {','.join(args.algos)} x {args.seeds} seeds on {preset}, command {len(calls) + 1} of "
          f"{args.max_calls}, {left:,.0f} s", flush=True)
    started = time.time()
    failure = None
    try:
        train_cohort(cfgs, run_dirs=dirs, time_limit_s=left,
                     on_epoch=[watch_reference if i == reference else None for i in range(len(cfgs))])
    except (NonFiniteError, ConfigError) as err:
        failure = str(err)
    device = results.device_name()
    cells = [results.export_run(d, folder, grid=f"answer-{task}", device=device) for d in run_dirs]
    calls.append(dict(time_limit_s=round(left, 1), wall_s=round(time.time() - started, 1),
                      env_steps=int(cells[0].env_steps[-1]) if len(cells[0].env_steps) else 0, device=device,
                      date=time.strftime("%Y-%m-%d")))
    flat = answer.flattened(answer.iqm_curve(cells[reference].eval_return))
    status = ("failed" if failure else "flattened" if flat else "finished" if all(c.finished for c in cells)
              else "calls" if len(calls) >= args.max_calls else "unfinished")
    if status in answer.STATUS_DONE:  # the grid's budget is what its stop rule gave it
        for cell in cells:
            results.write_cell(dataclasses.replace(cell, total_steps=int(cell.env_steps[-1])), folder)
    answer.write_json(folder / "task.json", dict(
        {**state}, task=task, preset=preset, algos=args.algos, seeds=args.seeds, set=args.sets,
        eval_every=cfgs[0].eval_every, env_steps=calls[-1]["env_steps"], calls=calls, status=status,
        failure=failure, wall_s=round(max(float(c.wall_s[-1]) for c in cells if len(c.wall_s)), 1),
        versions=cells[0].versions, git=cells[0].git))
    print(f"[{task}] grid: {status}" + (f" ({answer.STATUS_DONE[status]})" if status in answer.STATUS_DONE else "")
          + f", {calls[-1]['env_steps']:,} env steps per seed")
    if failure:
        print(f"[{task}] grid failed: {failure}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_DONE if status in answer.STATUS_DONE else EXIT_UNFINISHED


# --------------------------------------------------------------------------- the commands


def _publish(args: argparse.Namespace, task: str) -> None:
    """Copy what this command wrote of ``task`` from ``--work`` into ``--out``."""
    for folder in (layout.pilot_folder, layout.answer_folder):
        src = folder(args.work / "results", task)
        if src.is_dir() and args.out.resolve() != (args.work / "results").resolve():
            shutil.copytree(src, folder(args.out, task), dirs_exist_ok=True)


def next_steps(args: argparse.Namespace) -> int:
    """``--next``: the first task's next step, then the following ones while the time lasts."""
    deadline = time.time() + args.time_limit
    for task in args.tasks:  # bad input is refused before anything runs
        for regime in dict.fromkeys([*args.regimes, *([args.preset] if args.preset else [])]):
            pilot_configs(args, task, regime)
            grid_configs(args, task, regime)
    roots = [args.work / "results", args.results_root]
    code = EXIT_DONE
    with signals.graceful_stop():
        for task in args.tasks:
            while answer.grid_done(roots, task) is None:
                pilot = answer.pilot_done(roots, task)
                if pilot is None:
                    code = run_pilot(args, task, deadline)
                elif args.pilot_only:
                    break
                else:
                    code = run_grid_command(args, task, args.preset or pilot["winner"], deadline)
                _publish(args, task)
                done = answer.pilot_done if args.pilot_only else answer.grid_done
                if code != EXIT_DONE or signals.stop_requested() and done(roots, task) is None:
                    return code if code != EXIT_DONE else EXIT_UNFINISHED
    if code == EXIT_DONE:
        print("every task's pilot is done" if args.pilot_only else "every task of the answer is done")
    return code


def untrained(args: argparse.Namespace) -> int:
    """``--untrained TASK``: the eval return of each grid cell's initial policies, into its task.json."""
    import jax

    from apaa_jax.training.trainer import build_trainer

    task = args.untrained
    roots = [args.work / "results", args.results_root]
    pilot = answer.pilot_done(roots, task)
    preset = args.preset or (pilot or {}).get("winner")
    if not preset:
        raise ConfigError(f"--untrained: {task} has no pilot yet; give --preset")
    figures = {}
    for cfg in grid_configs(args, task, preset):
        # The initial policies do not depend on the replay capacity: a small one keeps this on a CPU.
        trainer = build_trainer(dataclasses.replace(cfg, buffer_size=max(cfg.num_envs * cfg.n_step, cfg.batch_size)))
        state = trainer.init()
        evaluation = jax.device_get(trainer.evaluate(state.agent, trainer.eval_keys(0)))
        figures[cfg.algo] = [round(float(x), 2) for x in evaluation["eval_return"]]
        print(f"{task}-{cfg.algo}: untrained return {sum(figures[cfg.algo]) / len(figures[cfg.algo]):,.1f} "
              f"(seeds {min(figures[cfg.algo]):,.1f} to {max(figures[cfg.algo]):,.1f})", flush=True)
    path = answer.answer_folder(args.results_root, task) / "task.json"
    data = answer.read_json(path) or dict(task=task)
    answer.write_json(path, dict(data, untrained_return=figures, untrained_device=jax.devices()[0].platform))
    return EXIT_DONE


def report(args: argparse.Namespace) -> int:
    """``--report``: every committed task's tables and figures, the pilots' tables, the verdict."""
    done = [t for t in args.tasks if answer.grid_done([args.results_root], t)]
    for task in args.tasks:
        if (pilot := answer.pilot_done([args.results_root], task)) is not None:
            (answer.pilot_folder(args.results_root, task) / "pilot.md").write_text(plots.pilot_markdown(pilot))
    for task in done:
        folder = answer.answer_folder(args.results_root, task)
        plots.write_figures(results.load_results(folder), folder)
    for task in args.tasks:
        print(answer.task_status([args.results_root], task))
    return EXIT_DONE


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.status:
            for task in args.tasks:
                print(answer.task_status([args.work / "results", args.results_root], task))
            return EXIT_DONE
        if args.pilot_child:
            return pilot_child(args)
        if args.untrained:
            return untrained(args)
        if args.report:
            return report(args)
        return next_steps(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
