"""The comparison grid: envs × algorithms, every cell one run with all its seeds vmapped, each resumable.

``experiments/run_grid.py`` is its command; its help gives the rules a user meets (the cell states,
``--time-limit``, ``--parallel`` and ``--gpus``, ``--cohort``, the exit codes). Here:

* ``plan``: every cell of a ``GridSpec`` with its config, built and validated before anything runs;
  ``cell_state``: ``done``, ``started`` (a complete checkpoint) or ``new``;
* ``run_cell`` and ``run_cohort``: one cell, or one env's cells as a cohort, trained or continued in this
  process and exported (``apaa_jax.analysis.results``); ``cohort_groups``: which cells train together;
* ``run_here``: the cells one after the other, none started with less time left than a first epoch took;
  ``run_workers``: up to ``parallel`` cells at once, each in a worker process (``python -m`` this module,
  given its one cell: ``worker_command``) with its share of the device memory and, with ``gpus``, one GPU
  (``worker_environment``); a signal to this process is passed on to them;
* ``run``: one invocation of the grid (its ``grid.json``, the signals, the summary, the exit code);
  ``status``: every cell's state.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, Iterable, Sequence

from apaa_jax.analysis import layout, results
from apaa_jax.config import ConfigError, TrainConfig, build_config, parse_overrides
from apaa_jax.config.cli import fail
from apaa_jax.runs import atomic_write, rundir, signals
from apaa_jax.studies.spec import child_command, child_payload, from_options

__all__ = ["EXIT_DONE", "EXIT_CONFIG", "EXIT_FAILED", "EXIT_UNFINISHED", "EXIT_INTERRUPTED", "GRID_KEYS",
           "GridSpec", "Cell", "plan", "cell_state", "export", "run_cell", "run_cohort", "cohort_groups", "run_here",
           "visible_gpus", "worker_environment", "worker_command", "run_workers", "run", "status"]

EXIT_DONE, EXIT_CONFIG, EXIT_FAILED, EXIT_UNFINISHED, EXIT_INTERRUPTED = 0, 2, 3, 75, 75
# Keys the grid sets itself: they are not --set's to give.
GRID_KEYS = {"env": "--envs", "algo": "--algos", "num_seeds": "--seeds", "preset": "--preset",
             "run_dir": "--runs-root", "resume": "(automatic)", "overwrite": "(automatic)"}
PROGRESS_EVERY_S = 60.0


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """What a grid is asked (``experiments/run_grid.py``'s options of the same names): its envs and
    algorithms, seeds (None: the preset's), preset ('' the library's), ``--set`` overrides of every
    cell, its name (``runs_root/name``; its results in ``results_folder``), the cells to run of it (``only``, as
    ``ENV:ALGO``; empty: all), and how: ``parallel`` worker processes, pinned to ``gpus``, or the cells
    of each env as one ``cohort``."""

    envs: list[str]
    algos: list[str]
    seeds: int | None
    preset: str
    sets: list[str]
    name: str
    runs_root: Path
    results_root: Path
    only: list[str]
    parallel: int
    gpus: list[int] | None
    cohort: bool

    @property
    def results_folder(self) -> Path:
        """The grid's folder in the results folder ``results_root`` (``apaa_jax.analysis.layout.grid_folder``):
        its cells and ``grid.json``."""
        return layout.grid_folder(self.results_root, self.name)


# --------------------------------------------------------------------------- the cells


@dataclasses.dataclass(frozen=True)
class Cell:
    """One (env, algo) run of the grid, with all its seeds."""

    env: str
    algo: str
    cfg: TrainConfig  # as asked, without run_dir / resume
    run_dir: Path
    results_dir: Path

    @property
    def name(self) -> str:
        return f"{self.env}-{self.algo}"


def plan(spec: GridSpec) -> list[Cell]:
    """Every cell of the grid (only ``spec.only``'s if given), each config built and validated;
    ConfigError on bad input, before anything is run or written."""
    sets = parse_overrides(spec.sets)
    for key in sets:
        if key in GRID_KEYS:
            raise ConfigError(f"{key}: set by the grid ({GRID_KEYS[key]}), not by --set")
    base = dict(sets, **({"preset": spec.preset} if spec.preset else {}), **({} if spec.seeds is None else {"num_seeds": str(spec.seeds)}))
    cells = []
    for env in spec.envs:
        for algo in spec.algos:
            # --set spans the algorithms: each cell takes the agent keys its algorithm reads
            cfg = build_config({"env": env, "algo": algo}, shared=base)  # names the allowed envs / algorithms
            cells.append(Cell(env, algo, cfg, spec.runs_root / spec.name / f"{env}-{algo}", spec.results_folder))
    if spec.only:
        known = {f"{c.env}:{c.algo}": c for c in cells}
        unknown = [o for o in spec.only if o not in known]
        if unknown:
            raise ConfigError(f"--only: {', '.join(unknown)} not in the grid; allowed: {', '.join(known)}")
        cells = [known[o] for o in dict.fromkeys(spec.only)]
    return cells


def cell_state(cell: Cell) -> str:
    """``done`` (last metrics row at the final env step), ``started`` (a complete checkpoint to
    resume from) or ``new``."""
    rows = rundir.read_metrics(cell.run_dir)
    if rows and rows[-1]["env_steps"] >= results.final_env_steps(cell.cfg):
        return "done"
    from apaa_jax.runs.checkpoint import has_checkpoint

    return "started" if has_checkpoint(cell.run_dir) else "new"


def _results_stale(cell: Cell) -> bool:
    path = results.cell_path(cell.results_dir, cell.env, cell.algo)
    metrics = rundir.metrics_path(cell.run_dir)
    return not path.is_file() or (metrics.is_file() and metrics.stat().st_mtime > path.stat().st_mtime)


def export(cell: Cell, grid: str, device: str) -> None:
    """Write the cell's results if its run has logged any evaluation."""
    if rundir.read_metrics(cell.run_dir):
        results.export_run(cell.run_dir, cell.results_dir, grid=grid, device=device)


class _Progress:
    """A line per cell at its first evaluation and then at most every PROGRESS_EVERY_S seconds;
    ``on_first_epoch`` gets the seconds from this object's creation to the first epoch's row."""

    def __init__(self, cell: Cell, on_first_epoch: Callable[[float], None] | None = None):
        self.cell, self.last = cell, -float("inf")
        self.created, self.on_first_epoch = time.monotonic(), on_first_epoch

    def __call__(self, row: dict) -> None:
        if self.on_first_epoch is not None:
            self.on_first_epoch(time.monotonic() - self.created)
            self.on_first_epoch = None
        if time.monotonic() - self.last >= PROGRESS_EVERY_S:
            self.last = time.monotonic()
            print(f"[{self.cell.name}] {row['env_steps']:,}/{results.final_env_steps(self.cell.cfg):,} env steps, "
                  f"eval return {row['eval_return_mean']:,.1f}, {row['wall_s']:,.0f} s", flush=True)


def run_cell(cell: Cell, time_left: float | None, *, grid: str, device: str,
             on_first_epoch: Callable[[float], None] | None = None) -> str:
    """Train (or continue) one cell in this process and export it; returns ``done``, ``unfinished``
    or ``failed: ...``."""
    from apaa_jax.runs.loop import NonFiniteError, train
    from apaa_jax.runs.resume import runs_in_dirs

    state = cell_state(cell)
    if state == "done":
        if _results_stale(cell):
            export(cell, grid, device)
        return "done"
    (cfg,), (run_dir,) = runs_in_dirs([cell.cfg], [cell.run_dir], resume=state == "started")
    print(f"[{cell.name}] {'continuing' if state == 'started' else 'starting'} in {cell.run_dir}", flush=True)
    try:
        result = train(cfg, run_dir=run_dir, progress=False, time_limit_s=time_left,
                       on_epoch=_Progress(cell, on_first_epoch))
        status = "done" if result.finished else "unfinished"
    except (NonFiniteError, ConfigError) as err:
        status = f"failed: {err}"
    finally:
        export(cell, grid, device)
    return status


def run_cohort(cells: Sequence[Cell], time_left: float | None, *, grid: str, device: str,
               on_first_epoch: Callable[[float], None] | None = None) -> dict[str, str]:
    """Train (or continue) the cells of one env together and export them; each cell's status as
    ``run_cell`` gives it. The cells must all be new or all started."""
    from apaa_jax.runs.loop import NonFiniteError, train_cohort
    from apaa_jax.runs.resume import runs_in_dirs

    started = cell_state(cells[0]) == "started"
    cfgs, run_dirs = runs_in_dirs([c.cfg for c in cells], [c.run_dir for c in cells], resume=started)
    names = ", ".join(c.name for c in cells)
    print(f"[{names}] {'continuing' if started else 'starting'} as one cohort", flush=True)
    try:
        done = train_cohort(cfgs, run_dirs=run_dirs, time_limit_s=time_left,
                            on_epoch=[_Progress(c, on_first_epoch if i == 0 else None) for i, c in enumerate(cells)])
        statuses = {c.name: "done" if r.finished else "unfinished" for c, r in zip(cells, done)}
    except (NonFiniteError, ConfigError) as err:
        statuses = {c.name: f"failed: {err}" for c in cells}
    finally:
        for cell in cells:
            export(cell, grid, device)
    return statuses


def cohort_groups(cells: Sequence[Cell]) -> list[list[Cell]]:
    """The cells in groups to train together: per env, its unfinished cells if they are all new or
    all started (and more than one); every other cell alone."""
    states = {c.name: cell_state(c) for c in cells}  # each reads its run directory: once
    groups: list[list[Cell]] = []
    for env in dict.fromkeys(c.env for c in cells):
        mine = [c for c in cells if c.env == env]
        todo = [c for c in mine if states[c.name] != "done"]
        if len(todo) > 1 and len({states[c.name] for c in todo}) == 1:
            groups += [[c] for c in mine if c not in todo] + [todo]
        else:
            groups += [[c] for c in mine]
    return groups


# --------------------------------------------------------------------------- running the grid


def _time_left(deadline: float | None) -> float | None:
    """Seconds to ``deadline`` (a ``time.time()``: workers get their parent's, start-up included)."""
    return None if deadline is None else deadline - time.time()


def run_here(cells: Sequence[Cell], deadline: float | None, grid: str, cohort: bool = False) -> dict[str, str]:
    """The cells one after the other in this process (with ``cohort``, each env's cells together).

    With a ``deadline``, a group is not started once the time left is shorter than the longest
    first epoch (compiles included) of the groups before it: that epoch would run to its end
    past the deadline, and a hard limit around the command would cut it off with nothing saved.
    """
    device = results.device_name()
    statuses = {}
    first_epochs: list[float] = []
    for group in cohort_groups(cells) if cohort else [[c] for c in cells]:
        if signals.stop_requested():  # SIGTERM/SIGINT: the cell before stopped at a checkpoint; start no other
            statuses.update({c.name: "not started (stopped by a signal)" for c in group})
            continue
        left = _time_left(deadline)
        if left is not None and left <= max(first_epochs, default=0.0) and any(cell_state(c) != "done" for c in group):
            statuses.update({c.name: "not started (time limit)" for c in group})
            continue
        try:
            if len(group) > 1:
                statuses.update(run_cohort(group, left, grid=grid, device=device, on_first_epoch=first_epochs.append))
            else:
                statuses[group[0].name] = run_cell(group[0], left, grid=grid, device=device,
                                                   on_first_epoch=first_epochs.append)
        except Exception as err:  # a crash of one cell must not stop the grid; its checkpoints stay
            traceback.print_exc()
            statuses.update({c.name: f"failed: {type(err).__name__}: {err}" for c in group})
        for cell in group:
            print(f"[{cell.name}] {statuses[cell.name]}", flush=True)
    return statuses


_RC_STATUS = {EXIT_DONE: "done", EXIT_UNFINISHED: "unfinished", EXIT_FAILED: "failed", EXIT_CONFIG: "failed"}


def worker_command(spec: GridSpec, cell: Cell, deadline: float | None) -> list[str]:
    """The worker process of ``cell``: this module given the grid with that one cell (``only``), its
    folders made absolute, and the parent's ``deadline``."""
    mine = dataclasses.replace(spec, only=[f"{cell.env}:{cell.algo}"], parallel=1, gpus=None, cohort=False,
                               runs_root=spec.runs_root.resolve(), results_root=spec.results_root.resolve())
    return child_command(__spec__.name, spec=mine, deadline=deadline)  # the module's name, also run as __main__


def _tail(path: Path, lines: int = 3) -> str:
    text = path.read_text(errors="replace").strip().splitlines() if path.is_file() else []
    return " | ".join(text[-lines:])


def visible_gpus(environ: dict[str, str]) -> list[str] | None:
    """The entries of ``CUDA_VISIBLE_DEVICES`` (what GPU id i means to a process), None if it is unset."""
    text = environ.get("CUDA_VISIBLE_DEVICES")
    return None if text is None else [d.strip() for d in text.split(",") if d.strip()]


def worker_environment(environ: dict[str, str], parallel: int, gpus: Sequence[int] | None,
                       slot: int) -> dict[str, str]:
    """The environment of the worker in ``slot`` (0 .. parallel−1): its share of the device memory
    (``XLA_PYTHON_CLIENT_MEM_FRACTION``: the parent's, 0.75 by default, over the workers that share
    a GPU) and, with ``gpus``, the one GPU it sees (``gpus[slot % len(gpus)]``, an id as this process
    numbers its GPUs, i.e. within its ``CUDA_VISIBLE_DEVICES`` if set)."""
    sharing = parallel if not gpus else -(-parallel // len(gpus))
    share = float(environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.75")) / sharing
    env = {**environ, "XLA_PYTHON_CLIENT_MEM_FRACTION": f"{share:.3f}"}
    if gpus:
        gpu = gpus[slot % len(gpus)]
        visible = visible_gpus(environ)
        env["CUDA_VISIBLE_DEVICES"] = visible[gpu] if visible is not None else str(gpu)
    return env


def run_workers(cells: Sequence[Cell], spec: GridSpec, deadline: float | None) -> dict[str, str]:
    """Up to ``spec.parallel`` cells at once, each in a worker process (``worker_command``); a
    finished worker's slot (and GPU, with ``spec.gpus``) goes to the next cell."""
    logs = spec.runs_root / spec.name / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    statuses: dict[str, str] = {}
    pending = [c for c in cells if cell_state(c) != "done" or _results_stale(c)]
    statuses.update({c.name: "done" for c in cells if c not in pending})
    running: dict[subprocess.Popen, tuple[Cell, Path, int]] = {}
    free_slots = list(range(spec.parallel))
    try:
        while pending or running:
            if signals.stop_requested() and pending:  # the running workers got the signal too
                statuses.update({c.name: "not started (stopped by a signal)" for c in pending})
                pending = []
            while pending and len(running) < spec.parallel:
                left = _time_left(deadline)
                if left is not None and left <= 0:
                    statuses.update({c.name: "not started (time limit)" for c in pending})
                    pending = []
                    break
                cell, slot = pending.pop(0), free_slots.pop(0)
                log = logs / f"{cell.name}.log"
                env = worker_environment(dict(os.environ), spec.parallel, spec.gpus, slot)
                with log.open("a") as fh:
                    proc = subprocess.Popen(worker_command(spec, cell, deadline), env=env, stdout=fh,
                                            stderr=subprocess.STDOUT, start_new_session=True)
                running[proc] = (cell, log, slot)
                _WORKERS.add(proc)
                where = f" on GPU {env['CUDA_VISIBLE_DEVICES']}" if spec.gpus else ""
                print(f"[{cell.name}] worker {proc.pid} started{where}, log {log}", flush=True)
            for proc in [p for p in running if p.poll() is not None]:
                cell, log, slot = running.pop(proc)
                _WORKERS.discard(proc)
                free_slots = sorted([*free_slots, slot])
                status = _RC_STATUS.get(proc.returncode, f"failed (exit code {proc.returncode})")
                if status != "done" and status != "unfinished":
                    status += f": {_tail(log)}"
                statuses[cell.name] = status
                print(f"[{cell.name}] {status}", flush=True)
            time.sleep(0.5)
    finally:
        _stop(running, signal_sent=signals.stop_requested())
        _WORKERS.difference_update(running)
    return statuses


# The running --parallel workers, to which a signal to this process is passed on.
_WORKERS: set[subprocess.Popen] = set()


def _pass_on(signum: int, first: bool) -> None:
    """A signal's request to this process, for the running --parallel workers too: the first one
    passed on (each worker stops after its epoch with a checkpoint), a later one (not of the first
    one's burst: ``apaa_jax.runs.signals``) ending them at once with SIGKILL (a signal passed on again could
    fall within a worker's own window), each keeping its newest complete checkpoint."""
    for proc in list(_WORKERS):
        try:
            if first:
                proc.send_signal(signum)
            else:
                proc.kill()
        except OSError:
            pass
    if first:
        print(f"\n{signals.signal_name(signum)}: stopping every running cell after its epoch with a checkpoint; "
              f"{signals.stop_now_hint()}", file=sys.stderr, flush=True)
        return
    print(f"{signals.signal_name(signum)} again: stopping the cells now; rerun the same command to continue each "
          f"from its newest complete checkpoint", file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


def _stop(workers: Iterable[subprocess.Popen], grace_s: float = 60.0, signal_sent: bool = False) -> None:
    """SIGTERM every worker (each stops at its next epoch boundary with a checkpoint and exports its
    results), SIGKILL what outlives ``grace_s``. With ``signal_sent`` they have it already (a second
    one would stop them at once): only wait, as long as they take."""
    workers = list(workers)
    if signal_sent:
        for proc in workers:
            proc.wait()
        return
    for proc in workers:
        proc.terminate()
    end = time.monotonic() + grace_s
    for proc in workers:
        try:
            proc.wait(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _recorded_command(argv: Sequence[str]) -> str:
    """The command line as ``grid.json`` records it: the values of ``--runs-root`` and
    ``--results-root`` as RUNS and RESULTS (the folders are the machine's, not the grid's)."""
    shown, placeholder = [], {"--runs-root": "RUNS", "--results-root": "RESULTS"}
    for i, arg in enumerate(argv):
        flag, _, value = arg.partition("=")
        if value and flag in placeholder:
            shown.append(f"{flag}={placeholder[flag]}")
        elif i and argv[i - 1] in placeholder:
            shown.append(placeholder[argv[i - 1]])
        else:
            shown.append(arg)
    return " ".join(shown)


def _write_grid_json(spec: GridSpec, cells: Sequence[Cell], command: Sequence[str]) -> None:
    record = dict(name=spec.name, envs=spec.envs, algos=spec.algos, seeds=spec.seeds, preset=spec.preset,
                  set=spec.sets, runs=f"RUNS/{spec.name}", cells=[c.name for c in cells],
                  command=_recorded_command(command), updated_at=time.strftime("%Y-%m-%d %H:%M:%S"))
    atomic_write.write_text(spec.results_folder / layout.GRID_SPEC_NAME, json.dumps(record, indent=1) + "\n")


def _exit_code(statuses: dict[str, str]) -> int:
    if any(s.startswith("failed") for s in statuses.values()):
        return EXIT_FAILED
    return EXIT_DONE if all(s == "done" for s in statuses.values()) else EXIT_UNFINISHED


def _checked_plan(spec: GridSpec) -> tuple[list[Cell], dict[str, str]]:
    """``plan`` and each cell's state; ConfigError where a done or started cell's run was made with a
    config that computes otherwise."""
    from apaa_jax.runs.resume import check_same_config

    cells = plan(spec)
    states = {c.name: cell_state(c) for c in cells}
    for c in cells:
        if states[c.name] != "new":
            check_same_config(c.run_dir, c.cfg, c.name)
    return cells, states


def status(spec: GridSpec) -> int:
    """Print every cell's state and the env steps it reached; the exit code (2 for bad input)."""
    try:
        cells, states = _checked_plan(spec)
    except ConfigError as err:
        return fail(err, EXIT_CONFIG)
    for c in cells:
        rows = rundir.read_metrics(c.run_dir)
        reached = rows[-1]["env_steps"] if rows else 0
        print(f"{c.name:<24} {states[c.name]:<8} {reached:>10,}/{results.final_env_steps(c.cfg):,} env steps")
    return EXIT_DONE


def run(spec: GridSpec, deadline: float | None = None, *, started: float | None = None,
        command: Sequence[str] = ()) -> int:
    """One invocation of the grid: every unfinished cell trained until ``deadline`` (a ``time.time()``;
    None: none), then a summary from ``started`` (default now); the exit code. A whole grid (no
    ``only``) records itself in its ``results_folder``'s ``grid.json``, with ``command`` as its command line."""
    started = time.time() if started is None else started
    try:
        cells, _ = _checked_plan(spec)
    except ConfigError as err:
        return fail(err, EXIT_CONFIG)
    if not spec.only:
        _write_grid_json(spec, cells, command)
    try:
        with signals.graceful_stop(on_first=lambda s: _pass_on(s, True), on_second=lambda s: _pass_on(s, False)):
            if spec.parallel > 1 and (len(cells) > 1 or spec.gpus):
                statuses = run_workers(cells, spec, deadline)
            else:
                statuses = run_here(cells, deadline, spec.name, cohort=spec.cohort)
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to continue", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"grid {spec.name}: {sum(s == 'done' for s in statuses.values())}/{len(statuses)} cells done "
          f"in {time.time() - started:,.0f} s; results in {spec.results_folder}")
    for name, cell_status in statuses.items():
        if cell_status != "done":
            print(f"  {name}: {cell_status}")
    if signals.stop_requested():
        print(f"stopped by {signals.signal_name()}; rerun the same command to continue", file=sys.stderr)
        return EXIT_INTERRUPTED
    return _exit_code(statuses)


def _worker_main(argv: Sequence[str]) -> int:
    """A ``--parallel`` worker: its one cell of the grid, until the parent's deadline."""
    payload = child_payload(argv)
    return run(from_options(GridSpec, payload["spec"]), payload["deadline"])


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
