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
``--parallel K`` trains up to K cells at once in worker processes (this script with ``--only``),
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
from apaa_jax.runs import atomic_write, rundir, signals
from apaa_jax.agents import ALGORITHMS
from apaa_jax.config.cli import OneLineParser
from apaa_jax.config import ConfigError, TrainConfig, build_config, parse_overrides

EXIT_DONE, EXIT_CONFIG, EXIT_FAILED, EXIT_UNFINISHED, EXIT_INTERRUPTED = 0, 2, 3, 75, 75
# Keys the grid sets itself: they are not --set's to give.
GRID_KEYS = {"env": "--envs", "algo": "--algos", "num_seeds": "--seeds", "preset": "--preset",
             "run_dir": "--runs-root", "resume": "(automatic)", "overwrite": "(automatic)"}
PROGRESS_EVERY_S = 60.0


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
    # A worker's deadline: its parent's, as a time.time().
    p.add_argument("--deadline", type=float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.parallel < 1:
        p.error(f"--parallel: must be at least 1; got {args.parallel}")
    if args.cohort and args.parallel > 1:
        p.error(f"--cohort: trains on one device in this process; use it with --parallel 1 (got {args.parallel})")
    if args.gpus is not None and (args.cohort or args.parallel < 2):
        p.error("--gpus: pins the --parallel workers to GPUs; use it with --parallel 2 or more and without --cohort")
    if args.gpus is not None and any(s.split("=", 1)[0].strip() == "devices" for s in args.sets):
        p.error("--gpus: each worker sees one GPU; drop --set devices=...")
    visible = _visible_gpus(os.environ)
    if args.gpus is not None and visible is not None and max(args.gpus) >= len(visible):
        p.error(f"--gpus: CUDA_VISIBLE_DEVICES={','.join(visible)} makes ids 0 to {len(visible) - 1} visible; "
                f"got {','.join(map(str, args.gpus))}")
    if args.time_limit is not None and args.time_limit <= 0:
        p.error(f"--time-limit: must be positive; got {args.time_limit}")
    if not args.name or "/" in args.name or args.name.startswith("."):
        p.error(f"--name: a plain folder name is needed; got {args.name!r}")
    return args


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


def plan(args: argparse.Namespace) -> list[Cell]:
    """Every cell of the grid (only ``--only``'s if given), each config built and validated;
    ConfigError on bad input, before anything is run or written."""
    sets = parse_overrides(args.sets)
    for key in sets:
        if key in GRID_KEYS:
            raise ConfigError(f"{key}: set by the grid ({GRID_KEYS[key]}), not by --set")
    base = dict(sets, **({"preset": args.preset} if args.preset else {}), **({} if args.seeds is None else {"num_seeds": str(args.seeds)}))
    cells = []
    for env in args.envs:
        for algo in args.algos:
            # --set spans the algorithms: each cell takes the agent keys its algorithm reads
            cfg = build_config({"env": env, "algo": algo}, shared=base)  # names the allowed envs / algorithms
            cells.append(Cell(env, algo, cfg, args.runs_root / args.name / f"{env}-{algo}",
                              layout.grid_folder(args.results_root, args.name)))
    if args.only:
        known = {f"{c.env}:{c.algo}": c for c in cells}
        unknown = [o for o in args.only if o not in known]
        if unknown:
            raise ConfigError(f"--only: {', '.join(unknown)} not in the grid; allowed: {', '.join(known)}")
        cells = [known[o] for o in dict.fromkeys(args.only)]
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


def _worker_command(args: argparse.Namespace, cell: Cell, deadline: float | None) -> list[str]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--envs", ",".join(args.envs), "--algos",
           ",".join(args.algos), "--name", args.name, "--runs-root", str(args.runs_root.resolve()),
           "--results-root", str(args.results_root.resolve()), "--only", f"{cell.env}:{cell.algo}"]
    cmd += ["--preset", args.preset] if args.preset else []
    cmd += ["--seeds", str(args.seeds)] if args.seeds is not None else []
    cmd += ["--set", *args.sets] if args.sets else []
    cmd += ["--deadline", repr(deadline)] if deadline is not None else []
    return cmd


def _tail(path: Path, lines: int = 3) -> str:
    text = path.read_text(errors="replace").strip().splitlines() if path.is_file() else []
    return " | ".join(text[-lines:])


def _visible_gpus(environ: dict[str, str]) -> list[str] | None:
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
        visible = _visible_gpus(environ)
        env["CUDA_VISIBLE_DEVICES"] = visible[gpu] if visible is not None else str(gpu)
    return env


def run_workers(cells: Sequence[Cell], args: argparse.Namespace, deadline: float | None) -> dict[str, str]:
    """Up to ``args.parallel`` cells at once, each in a worker process (this script with ``--only``);
    a finished worker's slot (and GPU, with ``--gpus``) goes to the next cell."""
    logs = args.runs_root / args.name / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    statuses: dict[str, str] = {}
    pending = [c for c in cells if cell_state(c) != "done" or _results_stale(c)]
    statuses.update({c.name: "done" for c in cells if c not in pending})
    running: dict[subprocess.Popen, tuple[Cell, Path, int]] = {}
    free_slots = list(range(args.parallel))
    try:
        while pending or running:
            if signals.stop_requested() and pending:  # the running workers got the signal too
                statuses.update({c.name: "not started (stopped by a signal)" for c in pending})
                pending = []
            while pending and len(running) < args.parallel:
                left = _time_left(deadline)
                if left is not None and left <= 0:
                    statuses.update({c.name: "not started (time limit)" for c in pending})
                    pending = []
                    break
                cell, slot = pending.pop(0), free_slots.pop(0)
                log = logs / f"{cell.name}.log"
                env = worker_environment(dict(os.environ), args.parallel, args.gpus, slot)
                with log.open("a") as fh:
                    proc = subprocess.Popen(_worker_command(args, cell, deadline), env=env, stdout=fh,
                                            stderr=subprocess.STDOUT, start_new_session=True)
                running[proc] = (cell, log, slot)
                _WORKERS.add(proc)
                where = f" on GPU {env['CUDA_VISIBLE_DEVICES']}" if args.gpus else ""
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


def _write_grid_json(args: argparse.Namespace, cells: Sequence[Cell]) -> None:
    spec = dict(name=args.name, envs=args.envs, algos=args.algos, seeds=args.seeds, preset=args.preset,
                set=args.sets, runs=f"RUNS/{args.name}", cells=[c.name for c in cells],
                command=_recorded_command(sys.argv), updated_at=time.strftime("%Y-%m-%d %H:%M:%S"))
    atomic_write.write_text(layout.grid_folder(args.results_root, args.name) / layout.GRID_SPEC_NAME,
                            json.dumps(spec, indent=1) + "\n")


def _exit_code(statuses: dict[str, str]) -> int:
    if any(s.startswith("failed") for s in statuses.values()):
        return EXIT_FAILED
    return EXIT_DONE if all(s == "done" for s in statuses.values()) else EXIT_UNFINISHED


def main(argv: Sequence[str] | None = None) -> int:
    started = time.time()
    args = parse_args(sys.argv[1:] if argv is None else argv)
    deadline = args.deadline if args.time_limit is None else started + args.time_limit
    try:
        cells = plan(args)
        states = {c.name: cell_state(c) for c in cells}
        from apaa_jax.runs.resume import check_same_config

        for c in cells:  # a done or started cell's run must have been made with a config that computes the same
            if states[c.name] != "new":
                check_same_config(c.run_dir, c.cfg, c.name)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_CONFIG
    if args.status:
        for c in cells:
            rows = rundir.read_metrics(c.run_dir)
            reached = rows[-1]["env_steps"] if rows else 0
            print(f"{c.name:<24} {states[c.name]:<8} {reached:>10,}/{results.final_env_steps(c.cfg):,} env steps")
        return EXIT_DONE
    if not args.only:
        _write_grid_json(args, cells)
    try:
        with signals.graceful_stop(on_first=lambda s: _pass_on(s, True), on_second=lambda s: _pass_on(s, False)):
            if args.parallel > 1 and (len(cells) > 1 or args.gpus):
                statuses = run_workers(cells, args, deadline)
            else:
                statuses = run_here(cells, deadline, args.name, cohort=args.cohort)
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to continue", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"grid {args.name}: {sum(s == 'done' for s in statuses.values())}/{len(statuses)} cells done "
          f"in {time.time() - started:,.0f} s; results in {layout.grid_folder(args.results_root, args.name)}")
    for name, status in statuses.items():
        if status != "done":
            print(f"  {name}: {status}")
    if signals.stop_requested():
        print(f"stopped by {signals.signal_name()}; rerun the same command to continue", file=sys.stderr)
        return EXIT_INTERRUPTED
    return _exit_code(statuses)


if __name__ == "__main__":
    sys.exit(main())
