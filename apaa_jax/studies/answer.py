"""Running the answer's protocol (``apaa_jax.analysis.answer`` holds it): each task's pilot, then the
commands of its grid, the untrained figure, the report; ``experiments/answer.py`` is the command.

* ``next_steps``: the first task not done, its pilot (``run_pilot``: each regime an *arm*, a fresh
  process, ``python -m`` this module, given ``budget_s`` from its launch: ``pilot_child``) if none is
  there, else the next command of its grid (``run_grid_command``: every cell as one cohort, continued
  from the checkpoints a previous command left in ``work``), then the following steps while the time
  lasts; what each step wrote of a task is copied from ``work`` into ``out``;
* ``untrained``: the return of the grid's initial policies; ``report``: the committed tasks' tables,
  figures and verdict; ``status``: where each task stands.

An ``AnswerSpec`` is what the command asks; ``pilot_configs`` and ``grid_configs`` are its runs' configs.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from apaa_jax.analysis import answer as protocol
from apaa_jax.analysis import layout, plots, results
from apaa_jax.config import ConfigError, build_config, parse_overrides
from apaa_jax.config.cli import fail
from apaa_jax.runs import signals
from apaa_jax.studies.spec import child_command, child_payload, from_options

__all__ = ["EXIT_DONE", "EXIT_CONFIG", "EXIT_FAILED", "EXIT_UNFINISHED", "AnswerSpec", "pilot_configs",
           "grid_configs", "pilot_child", "run_pilot", "run_grid_command", "next_steps", "untrained", "report",
           "status"]

EXIT_DONE, EXIT_CONFIG, EXIT_FAILED, EXIT_UNFINISHED = 0, 2, 3, 75
PILOT_GRACE_S = 90.0  # past its budget a pilot regime still saves, exports and exits; killed after this
SAVE_MARGIN_S = 45.0  # kept free below the time limit for the grid's checkpoint save and export
MIN_GRID_CALL_S = 120.0  # a grid command is not started with less time than this left
UNBOUNDED_STEPS = 1 << 30  # the grid's total_steps: its stop rule ends it (apaa_jax.analysis.answer)
OWN_KEYS = ("env", "algo", "preset", "num_seeds", "run_dir", "resume", "overwrite")


@dataclasses.dataclass(frozen=True)
class AnswerSpec:
    """What the answer is asked (``experiments/answer.py``'s options of the same names): the tasks in the
    order they are done; the grid's algorithms, seeds, preset ('' the task's pilot winner) and commands
    per task; the pilot's algorithms, seeds, regimes and seconds per arm (``pilot_only``: no grid);
    ``--set`` overrides of every run; the committed results (``results_root``, read), where results are
    written (``out``) and the run directories (``work``); ``stop_after_epochs``, for the tests: each grid
    command asked to stop once that many epochs have logged."""

    tasks: list[str]
    algos: list[str]
    seeds: int
    pilot_algos: list[str]
    pilot_seeds: int
    regimes: list[str]
    budget_s: float
    preset: str
    pilot_only: bool
    max_calls: int
    sets: list[str]
    results_root: Path
    out: Path
    work: Path
    stop_after_epochs: int | None

    @property
    def work_results(self) -> Path:
        """The results folder inside ``work`` (laid out as the committed one, ``apaa_jax.analysis.layout``):
        what this machine's commands wrote, before ``next_steps`` copies a task's part into ``out``."""
        return self.work / layout.ROOT


# --------------------------------------------------------------------------- configs


def _overrides(spec: AnswerSpec) -> dict[str, str]:
    sets = parse_overrides(spec.sets)
    for key in sets:
        if key in OWN_KEYS:
            raise ConfigError(f"{key}: set by answer.py, not by --set")
    return sets


def pilot_configs(spec: AnswerSpec, task: str, regime: str):
    """The pilot's configs of ``regime`` on ``task``: one per pilot algorithm, unbounded in steps (the
    budget ends them), no checkpoint but the last (without buffers)."""
    shared = dict(preset=regime, num_seeds=str(spec.pilot_seeds), total_steps=str(UNBOUNDED_STEPS),
                  eval_every=str(protocol.PILOT_EVAL_EVERY.get(regime, 0) or ""), checkpoint_every="0",
                  checkpoint_buffer="false", tensorboard="false")
    shared = {k: v for k, v in shared.items() if v} | _overrides(spec)
    return [build_config({"env": task, "algo": algo}, shared=shared) for algo in spec.pilot_algos]


def grid_configs(spec: AnswerSpec, task: str, preset: str):
    """The grid's configs on ``task``: the task's defaults under ``preset`` for every algorithm, the
    grid's seeds and evaluation period, the buffer-state value bias at every evaluation (the paper's
    Fig. 5), unbounded in steps (its stop rule ends it), a checkpoint only when a command ends."""
    shared = dict(preset=preset, num_seeds=str(spec.seeds), total_steps=str(UNBOUNDED_STEPS),
                  eval_every=str(protocol.GRID_EVAL_EVERY.get(preset, 0) or ""), checkpoint_every="0",
                  buffer_bias="true", tensorboard="false")
    shared = {k: v for k, v in shared.items() if v} | _overrides(spec)
    return [build_config({"env": task, "algo": algo}, shared=shared) for algo in spec.algos]


# --------------------------------------------------------------------------- the pilot


def pilot_child(spec: AnswerSpec, task: str, regime: str, launched: float, same_card: str = "") -> int:
    """One regime of a pilot, in a fresh process launched at ``launched`` (a ``time.time()``): its cohort
    trained until ``spec.budget_s`` from that launch, each cell exported with its evaluations' times from
    launch. Refused (exit 2) on another card than ``same_card``, the card of the pilot's other arms."""
    from apaa_jax.runs.loop import train_cohort

    if same_card and results.device_name() != same_card:
        print(f"[{task}] pilot: {regime} not run: this machine's card is {results.device_name()}, the pilot's "
              f"other arms ran on {same_card}; one pilot's arms run on one card", file=sys.stderr)
        return EXIT_CONFIG
    cfgs = pilot_configs(spec, task, regime)
    runs = spec.work / "runs" / "pilot" / task / regime
    run_dirs = [runs / f"{task}-{cfg.algo}" for cfg in cfgs]
    for d in run_dirs:
        shutil.rmtree(d, ignore_errors=True)  # a pilot always starts afresh
    walls: dict[str, list[float]] = {cfg.algo: [] for cfg in cfgs}

    def recorder(algo):
        return lambda row: walls[algo].append(round(time.time() - launched, 3))

    budget_left = spec.budget_s - (time.time() - launched)
    train_cohort(cfgs, run_dirs=run_dirs, time_limit_s=budget_left, on_epoch=[recorder(c.algo) for c in cfgs])
    folder = layout.pilot_folder(spec.work_results, task) / regime
    device = results.device_name()
    for d in run_dirs:
        results.export_run(d, folder, grid=f"pilot-{task}-{regime}", device=device)
    protocol.write_json(folder / "launch.json", dict(launch_wall_s=walls, budget_s=spec.budget_s, set=spec.sets))
    return EXIT_DONE


def _arm_device(folder: Path) -> str:
    """The card an arm ran on (its cells', one program's)."""
    return results.load_results(folder)[0].device


def run_pilot(spec: AnswerSpec, task: str, deadline: float) -> int:
    """Each regime of ``task``'s pilot not yet run (an arm: ``protocol.pilot_arm``) while the time lasts,
    then, once every arm is there, the pilot's table and winner (``pilot.json``)."""
    roots = [spec.work_results, spec.results_root]
    folder = layout.pilot_folder(spec.work_results, task)
    asked = dict(budget_s=spec.budget_s, algos=spec.pilot_algos, seeds=spec.pilot_seeds, sets=spec.sets)
    kept = {r: protocol.pilot_arm(roots, task, r, **asked) for r in spec.regimes}
    todo = [r for r in spec.regimes if kept[r] is None]
    per_arm = spec.budget_s + PILOT_GRACE_S / 3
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
        cmd = child_command(__spec__.name, spec=spec, task=task, regime=regime, launched=launched,
                            same_card=next(iter(cards.values()), ""))
        print(f"[{task}] pilot: {regime}, {','.join(spec.pilot_algos)} x {spec.pilot_seeds} seeds, "
              f"{spec.budget_s:g} s from launch", flush=True)
        try:
            code = subprocess.run(cmd, timeout=spec.budget_s + PILOT_GRACE_S).returncode
        except subprocess.TimeoutExpired:
            code = "killed past its budget"
        if code == EXIT_CONFIG:
            return EXIT_CONFIG
        if code != 0:
            print(f"[{task}] pilot: {regime} failed ({code}); the pilot is incomplete", file=sys.stderr)
            return EXIT_FAILED
        cards[regime] = _arm_device(folder / regime)
    cells, walls = {}, {}
    for regime in spec.regimes:
        cells[regime] = results.load_results(folder / regime)
        walls[regime] = protocol.read_json(folder / regime / "launch.json")["launch_wall_s"]
    rows = protocol.pilot_rows(cells, walls, spec.budget_s)
    winner = protocol.pilot_winner(rows)
    first = next(iter(cells.values()))[0]
    protocol.write_json(folder / "pilot.json", dict(
        task=task, budget_s=spec.budget_s, regimes=spec.regimes, algos=spec.pilot_algos, seeds=spec.pilot_seeds,
        reference=protocol.REFERENCE, winner=winner, rows=rows, launch_wall_s=walls, set=spec.sets,
        device=first.device, versions=first.versions, git=first.git, date=time.strftime("%Y-%m-%d")))
    (folder / "pilot.md").write_text(plots.pilot_markdown(protocol.read_json(folder / "pilot.json")))
    print(f"[{task}] pilot: {winner} wins on {protocol.REFERENCE}")
    print(plots.pilot_markdown(protocol.read_json(folder / "pilot.json")))
    return EXIT_DONE


# --------------------------------------------------------------------------- the grid


def run_grid_command(spec: AnswerSpec, task: str, preset: str, deadline: float) -> int:
    """One command of ``task``'s grid: every cell as one cohort, continued from the checkpoints of the
    previous command if ``spec.work`` holds them, until SAC-t flattens or the time is up; then the cells'
    results and ``task.json``."""
    from apaa_jax.runs.checkpoint import has_checkpoint
    from apaa_jax.runs.loop import NonFiniteError, train_cohort
    from apaa_jax.runs.resume import runs_in_dirs

    folder = layout.answer_folder(spec.work_results, task)
    state = protocol.read_json(folder / layout.ANSWER_SPEC_NAME) or {}
    calls = list(state.get("calls", []))
    if len(calls) >= spec.max_calls:
        return EXIT_DONE
    left = deadline - time.time() - SAVE_MARGIN_S
    if left < MIN_GRID_CALL_S:
        print(f"[{task}] grid: {left + SAVE_MARGIN_S:,.0f} s left, not enough for a command; not started")
        return EXIT_UNFINISHED
    cfgs = grid_configs(spec, task, preset)
    run_dirs = [spec.work / "runs" / "answer" / task / f"{task}-{cfg.algo}" for cfg in cfgs]
    saved = [has_checkpoint(d) for d in run_dirs]
    if calls and not all(saved):
        raise ConfigError(f"--work: {task}'s grid ran {len(calls)} command(s) but its checkpoints are not all in "
                          f"{spec.work} (a new machine?); remove {folder / layout.ANSWER_SPEC_NAME} to start it again")
    for d in run_dirs if not calls else []:
        shutil.rmtree(d, ignore_errors=True)
    cfgs, dirs = runs_in_dirs(cfgs, run_dirs, resume=bool(calls))
    reference = spec.algos.index(protocol.REFERENCE)

    epochs = []

    def watch_reference(row):
        epochs.append(row["env_steps"])
        if protocol.flattened(protocol.iqm_curve(results.read_run_curves(run_dirs[reference]).eval_return)):
            signals.request_stop()  # the cohort stops after this epoch, with a checkpoint
        elif spec.stop_after_epochs is not None and len(epochs) >= spec.stop_after_epochs:
            signals.request_stop()

    from apaa_jax.runs.compile_cache import enable_persistent_cache

    enable_persistent_cache()  # the next command on this machine loads the cohort's programs instead of compiling them
    print(f"[{task}] grid: {','.join(spec.algos)} x {spec.seeds} seeds on {preset}, command {len(calls) + 1} of "
          f"{spec.max_calls}, {left:,.0f} s", flush=True)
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
    flat = protocol.flattened(protocol.iqm_curve(cells[reference].eval_return))
    status = ("failed" if failure else "flattened" if flat else "finished" if all(c.finished for c in cells)
              else "calls" if len(calls) >= spec.max_calls else "unfinished")
    if status in protocol.STATUS_DONE:  # the grid's budget is what its stop rule gave it
        for cell in cells:
            results.write_cell(dataclasses.replace(cell, total_steps=int(cell.env_steps[-1])), folder)
    protocol.write_json(folder / layout.ANSWER_SPEC_NAME, dict(
        {**state}, task=task, preset=preset, algos=spec.algos, seeds=spec.seeds, set=spec.sets,
        eval_every=cfgs[0].eval_every, env_steps=calls[-1]["env_steps"], calls=calls, status=status,
        failure=failure, wall_s=round(max(float(c.wall_s[-1]) for c in cells if len(c.wall_s)), 1),
        versions=cells[0].versions, git=cells[0].git))
    print(f"[{task}] grid: {status}" + (f" ({protocol.STATUS_DONE[status]})" if status in protocol.STATUS_DONE else "")
          + f", {calls[-1]['env_steps']:,} env steps per seed")
    if failure:
        print(f"[{task}] grid failed: {failure}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_DONE if status in protocol.STATUS_DONE else EXIT_UNFINISHED


# --------------------------------------------------------------------------- the steps


def _publish(spec: AnswerSpec, task: str) -> None:
    """Copy what this command wrote of ``task`` from ``spec.work`` into ``spec.out``."""
    for folder in (layout.pilot_folder, layout.answer_folder):
        src = folder(spec.work_results, task)
        if src.is_dir() and spec.out.resolve() != spec.work_results.resolve():
            shutil.copytree(src, folder(spec.out, task), dirs_exist_ok=True)


def next_steps(spec: AnswerSpec, time_limit: float) -> int:
    """``--next``: the first task's next step, then the following ones while ``time_limit`` seconds from
    now last; ConfigError on bad input, before anything runs."""
    deadline = time.time() + time_limit
    for task in spec.tasks:  # bad input is refused before anything runs
        for regime in dict.fromkeys([*spec.regimes, *([spec.preset] if spec.preset else [])]):
            pilot_configs(spec, task, regime)
            grid_configs(spec, task, regime)
    roots = [spec.work_results, spec.results_root]
    code = EXIT_DONE
    with signals.graceful_stop():
        for task in spec.tasks:
            while protocol.grid_done(roots, task) is None:
                pilot = protocol.pilot_done(roots, task)
                if pilot is None:
                    code = run_pilot(spec, task, deadline)
                elif spec.pilot_only:
                    break
                else:
                    code = run_grid_command(spec, task, spec.preset or pilot["winner"], deadline)
                _publish(spec, task)
                done = protocol.pilot_done if spec.pilot_only else protocol.grid_done
                if code != EXIT_DONE or signals.stop_requested() and done(roots, task) is None:
                    return code if code != EXIT_DONE else EXIT_UNFINISHED
    if code == EXIT_DONE:
        print("every task's pilot is done" if spec.pilot_only else "every task of the answer is done")
    return code


def untrained(spec: AnswerSpec, task: str) -> int:
    """``--untrained TASK``: the eval return of each grid cell's initial policies, into its task.json."""
    import jax

    from apaa_jax.training.trainer import build_trainer

    roots = [spec.work_results, spec.results_root]
    pilot = protocol.pilot_done(roots, task)
    preset = spec.preset or (pilot or {}).get("winner")
    if not preset:
        raise ConfigError(f"--untrained: {task} has no pilot yet; give --preset")
    figures = {}
    for cfg in grid_configs(spec, task, preset):
        # The initial policies do not depend on the replay capacity: a small one keeps this on a CPU.
        trainer = build_trainer(dataclasses.replace(cfg, buffer_size=max(cfg.num_envs * cfg.n_step, cfg.batch_size)))
        state = trainer.init()
        evaluation = jax.device_get(trainer.evaluate(state.agent, trainer.eval_keys(0)))
        figures[cfg.algo] = [round(float(x), 2) for x in evaluation["eval_return"]]
        print(f"{task}-{cfg.algo}: untrained return {sum(figures[cfg.algo]) / len(figures[cfg.algo]):,.1f} "
              f"(seeds {min(figures[cfg.algo]):,.1f} to {max(figures[cfg.algo]):,.1f})", flush=True)
    path = layout.answer_spec_path(spec.results_root, task)
    data = protocol.read_json(path) or dict(task=task)
    protocol.write_json(path, dict(data, untrained_return=figures, untrained_device=jax.devices()[0].platform))
    return EXIT_DONE


def report(spec: AnswerSpec) -> int:
    """``--report``: every committed task's tables and figures, the pilots' tables, the verdict."""
    done = [t for t in spec.tasks if protocol.grid_done([spec.results_root], t)]
    for task in spec.tasks:
        if (pilot := protocol.pilot_done([spec.results_root], task)) is not None:
            (layout.pilot_folder(spec.results_root, task) / "pilot.md").write_text(plots.pilot_markdown(pilot))
    for task in done:
        folder = layout.answer_folder(spec.results_root, task)
        plots.write_figures(results.load_results(folder), folder)
    for task in spec.tasks:
        print(protocol.task_status([spec.results_root], task))
    for line in verdict(spec.results_root, done):
        print(line)
    return EXIT_DONE


def verdict(results_root: Path, tasks: Sequence[str]) -> list[str]:
    """The answer's verdict, one sentence per task of ``tasks`` (docs/results.md's, ``report.results_opening``),
    after the repository's summary and the documents it renders are brought up to date: the summary's
    ``report.ANSWER_PROTOCOL`` sources become the grids of ``tasks``, its other sources stay. Where
    ``results_root`` is no repository's results folder (one named ``results`` holding ``summary.json``, beside
    the documents ``report.DOCUMENTS``), nothing is written and the sentences come from the grids alone."""
    from apaa_jax.analysis import report

    if not tasks:
        return []
    summary = layout.summary_path(results_root)
    folder = Path(results_root).resolve()
    repository = (summary.is_file() and folder.name == layout.ROOT.name
                  and all((folder.parent / name).is_file() for name in report.DOCUMENTS))
    if not repository:
        grids = [report.Source(report.ANSWER_PROTOCOL, str(layout.answer_folder(folder, t))) for t in tasks]
        rows = report.summary_rows(grids, folder)  # absolute paths: read where they are
    else:
        kept, _ = report.read_summary(summary)
        answers = [report.Source(report.ANSWER_PROTOCOL, str(layout.answer_folder(layout.ROOT, t))) for t in tasks]
        files = report.updated_files(folder.parent, answers + [s for s in kept if s.protocol != report.ANSWER_PROTOCOL])
        for path in report.write_files(files):
            print(f"wrote {path}")
        _, rows = report.read_summary(summary)
    rows = [r for r in rows if r.protocol == report.ANSWER_PROTOCOL and r.task in tasks]
    opening = report.results_opening(rows, tasks=tasks, protocols=[report.ANSWER_PROTOCOL])
    return [line for line in opening.splitlines() if line.startswith("- **")]


def status(spec: AnswerSpec) -> int:
    """``--status``: where each task stands, in ``spec.work`` and the committed results."""
    for task in spec.tasks:
        print(protocol.task_status([spec.work_results, spec.results_root], task))
    return EXIT_DONE


def _pilot_child_main(argv: Sequence[str]) -> int:
    """One arm of a pilot (``run_pilot`` launches it): ``pilot_child`` of the JSON argument."""
    payload = child_payload(argv)
    try:
        return pilot_child(from_options(AnswerSpec, payload.pop("spec")), **payload)
    except ConfigError as err:
        return fail(err, EXIT_CONFIG)


if __name__ == "__main__":
    sys.exit(_pilot_child_main(sys.argv[1:]))
