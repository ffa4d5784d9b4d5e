"""The one pass of a run: plan, build, restore or init, epochs.

``train(cfg)`` is what the CLI and the notebooks call; ``train_cohort(cfgs)`` trains several runs of
one task as one program (``apaa_jax.training.cohort``). Both are the same pass, ``_train``:

1. plan: each run's config with its run directory fixed (the default is timestamped);
2. build: the device programs (``apaa_jax.training.trainer``, ``apaa_jax.training.cohort``), checked to fit the device;
3. restore or init: every run checked before any is written (a live writer, a used directory, a
   resume's checkpoint: ``apaa_jax.runs.resume``); then the directories taken (``rundir.prepare``,
   ``resume.continue_in``) and a fresh state from init where no checkpoint gives one;
4. epochs: the jitted epoch, then for each run the health checks (``apaa_jax.runs.health``), the
   evaluation and its metrics row (``apaa_jax.runs.logger``), the stop rule (``apaa_jax.runs.signals``)
   and the checkpoint (``resume.checkpoint_due``).

With ``cfg.resume`` a run continues that directory from its newest valid checkpoint: the metrics
file is cut back to the rows the checkpoint had seen, and the run then goes on exactly as the
uninterrupted one would have.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax

from apaa_jax.runs import checkpoint, health, logger, resume, rundir, runlock, signals, testhooks
from apaa_jax.training.cohort import Cohort, alone, build_cohort
from apaa_jax.training.compile_ahead import CompileAhead
from apaa_jax.config import TrainConfig
from apaa_jax.runs.distributed import is_primary
from apaa_jax.core.errors import ConfigError, NonFiniteError
from apaa_jax.training.memory import USABLE_FRACTION, check_run_memory
from apaa_jax.training.sharding import local_seeds
from apaa_jax.training.trainer import Trainer, TrainerState, build_trainer

__all__ = ["train", "train_cohort", "TrainResult", "NonFiniteError"]

OnEpoch = Callable[[dict[str, Any]], None]


@dataclasses.dataclass
class TrainResult:
    state: TrainerState
    rows: list[dict[str, Any]]
    run_dir: Path | None
    trainer: Trainer
    finished: bool = True  # False: stopped early by ``time_limit_s`` after a checkpoint; resume to go on
    diverged: bool = False  # some seed's policy scale σ passed DIVERGING_SCALE (warned once, during the run)


class _Run:
    """One run's side of the pass: its run directory, metrics rows, checkpoints and progress.

    The constructor only reads (a resume's checkpoint, the run directory's state) and raises
    ``ConfigError``, so that the runs of a cohort are all checked before any is written;
    ``begin`` writes the directory and opens the logs.
    """

    def __init__(self, cfg: TrainConfig, trainer: Trainer, *, write: bool, start: float):
        self.cfg, self.trainer, self.write, self.start = cfg, trainer, write, start
        self.path, self.rows, self.first_epoch, self.state, self.resumed = None, [], 0, None, None
        self.lock = self.logger = self.shard_log = self.saver = self.bar = None
        self.warned_diverging = False
        self.train_s = None  # the last epoch's training time, for the progress line's first ETA
        if write and is_primary():  # a live writer's directory is refused first, naming its pid (process 0
            # holds the lock for all processes of a run, so the others must not see it as another writer's)
            runlock.check_unlocked(cfg.resume or cfg.run_dir, "resume" if cfg.resume else "run_dir")
        if cfg.resume:
            self.resumed = resume.resume(cfg, trainer)  # refuses before anything is written
            self.rows, self.first_epoch, self.state = self.resumed.rows, self.resumed.first_epoch, self.resumed.state
            self.start -= (self.rows[-1].get("wall_s") or 0.0) if self.rows else 0.0
        elif write:
            rundir.check_run_dir(cfg)

    @property
    def diverged(self) -> bool:
        return self.warned_diverging or health.rows_diverged(self.rows)

    @property
    def needs_fresh(self) -> bool:
        """Does ``begin`` need a fresh state (a new run, or a checkpoint without its buffers)?"""
        return self.state is None or self.state.buffer is None

    def take_lock(self) -> None:
        """Hold the run directory's lock (``apaa_jax.runs.runlock``) until ``close``; ConfigError if another holds it."""
        if self.write and is_primary():
            where = self.resumed.run_dir if self.resumed is not None else Path(self.cfg.run_dir)
            self.lock = runlock.RunLock(where, "resume" if self.resumed is not None else "run_dir")

    def begin(self, progress: bool, fresh: Callable[[], TrainerState]) -> None:
        """Write the run directory (or cut a resumed one back to its checkpoint), fill in a state
        that needs it from ``fresh()``, and open the metrics, checkpoints and progress line."""
        cfg = self.cfg
        if self.write:
            self.path = self.resumed.run_dir if self.resumed is not None else rundir.prepare(cfg)
            if self.resumed is not None:
                resume.continue_in(self.resumed, cfg)
        if self.needs_fresh:
            new = fresh()
            if self.state is not None and self.first_epoch < cfg.num_epochs:
                print("warning: the checkpoint holds no replay buffers (checkpoint_buffer=false); they restart "
                      "empty, so this resume is not exact", file=sys.stderr)
            self.state = new if self.state is None else self.state.replace(buffer=new.buffer)
        path = self.path
        self.logger = logger.MetricsLogger(path, cfg.tensorboard) if path and is_primary() else None
        self.shard_log = (logger.ProcessLog(path, jax.process_index(), local_seeds(self.trainer.mesh, cfg.num_seeds),
                                            self.first_epoch) if path and jax.process_count() > 1 else None)
        self.saver = checkpoint.Checkpoints(path, cfg.keep_checkpoints) if path else None
        self.bar = (logger.ProgressLine(cfg.num_epochs * cfg.steps_per_epoch, first_steps=self.first_epoch * cfg.steps_per_epoch,
                                        warmup_steps=cfg.warmup_steps) if progress and is_primary() else None)

    def record(self, epoch: int, state: TrainerState, summary: dict[str, Any], train_s: float) -> dict[str, Any]:
        """After an epoch (``summary`` on the host): the non-finite guard, the divergence warning,
        the evaluation and its row."""
        cfg, trainer = self.cfg, self.trainer
        self.state, self.train_s = state, train_s
        env_steps = (epoch + 1) * cfg.steps_per_epoch
        health.check_finite(summary, env_steps)
        if not self.warned_diverging:  # once per run
            warning = health.diverging_scale_warning(cfg, summary, env_steps)
            self.warned_diverging = warning is not None
            if warning and is_primary():
                if self.bar:
                    self.bar.close()  # a terminal's progress line ends first
                print(warning, file=sys.stderr, flush=True)
        evaluation = jax.device_get(trainer.evaluation(state, epoch))
        row = logger.metrics_row(cfg, epoch, env_steps, time.perf_counter() - self.start, train_s, summary, evaluation)
        self.rows.append(row)
        for log in (self.logger, self.shard_log):
            if log:
                log.write(row)
        return row

    def finish_epoch(self, epoch: int, row: dict[str, Any], stopping: bool, on_epoch: OnEpoch | None) -> None:
        """After the row: a checkpoint's rows are all on disk. Saved synchronously (run_epoch donates the state)."""
        if self.saver and resume.checkpoint_due(self.cfg, epoch, stopping):
            step = resume.save(self.saver, self.trainer, self.state, epoch=epoch, rows=len(self.rows))
            testhooks.reached(f"saved {step}")
        if self.bar:
            self.bar.update(row["env_steps"], row["env_steps_per_s"], row["eval_return_mean"], train_s=self.train_s)
        if on_epoch:
            on_epoch(row)

    def close(self) -> None:
        for part in (self.bar, self.logger, self.saver):
            if part:
                part.close()
        if self.lock:
            self.lock.release()

    def result(self, finished: bool) -> TrainResult:
        return TrainResult(state=self.state, rows=self.rows, run_dir=self.path, trainer=self.trainer,
                           finished=finished, diverged=self.diverged)


def _epochs(cohort: Cohort, runs: Sequence[_Run], num_epochs: int, launched: float, time_limit_s: float | None,
            on_epoch: Sequence[OnEpoch | None], ahead: CompileAhead) -> bool:
    """The epoch loop of ``runs`` trained by ``cohort.run_epoch``, from their common first epoch; False
    if the time limit or a signal stopped it. Every run's evaluation compiles on ``ahead`` while the
    device computes the first epoch."""
    for epoch in range(runs[0].first_epoch, num_epochs):
        t0 = time.perf_counter()
        states, summaries = cohort.run_epoch(tuple(r.state for r in runs))
        if epoch == runs[0].first_epoch:
            for i, run in enumerate(runs):
                run.trainer.compile_ahead(ahead, *run.trainer.evaluation_programs, prefix=f"{i}:")
        summaries = jax.device_get(summaries)  # waits for the epoch: train_s is its compute, not its dispatch
        train_s = time.perf_counter() - t0
        ahead.wait()
        rows = [run.record(epoch, state, summary, train_s) for run, state, summary in zip(runs, states, summaries)]
        testhooks.reached(f"epoch {epoch} done")
        now = time.perf_counter()
        stopping = signals.stop_after_epoch(epoch, num_epochs, elapsed_s=now - launched, epoch_s=now - t0,
                                            time_limit_s=time_limit_s)
        for run, row, callback in zip(runs, rows, on_epoch):
            run.finish_epoch(epoch, row, stopping, callback)
        if stopping:
            return False
    return True


def _train(cfgs: Sequence[TrainConfig], run_dirs: Sequence[Path | str | None], build: Callable[[], Cohort], *,
           write: bool, progress: bool, on_epoch: Sequence[OnEpoch | None],
           time_limit_s: float | None) -> list[TrainResult]:
    """The pass of ``train`` and ``train_cohort``: plan, build (``build()``), restore or init, epochs.

    The compiles overlap (``apaa_jax.training.compile_ahead``): init (only if some run needs a fresh state;
    one init serves all) and the epoch compile at once while the run directories are written,
    and every run's evaluation compiles during the first epoch."""
    launched = time.perf_counter()
    # 1. plan
    planned = [dataclasses.replace(cfg, run_dir=str(d or rundir.default_run_dir(cfg)))  # fixed now: timestamped
               if d or (write and not cfg.run_dir and not cfg.resume) else cfg for cfg, d in zip(cfgs, run_dirs)]
    # 2. build
    cohort = build()
    for member in cohort.members:  # each its share of the device
        check_run_memory(member, fraction=USABLE_FRACTION / len(cohort.members))
    # 3. restore or init: every run checked (reads only), then locked, written and filled in
    runs = [_Run(cfg, member, write=write, start=launched) for cfg, member in zip(planned, cohort.members)]
    if len({r.first_epoch for r in runs}) > 1:
        raise ConfigError(f"resume: the runs of a cohort must continue from one epoch; their checkpoints are at "
                          f"epochs {[r.first_epoch for r in runs]}")
    num_epochs = cfgs[0].num_epochs
    if progress and is_primary() and (note := logger.cpu_budget_note(cfgs[0], first_epoch=runs[0].first_epoch)):
        print(note, file=sys.stderr, flush=True)
    fresh: list[TrainerState] = []

    def run_fresh(i: int) -> TrainerState:
        if not fresh:
            fresh.extend(cohort.init())
        return fresh[i]

    try:
        for run in runs:
            run.take_lock()
        with CompileAhead() as ahead:
            if runs[0].first_epoch < num_epochs:
                if progress and is_primary():
                    print(logger.COMPILING, file=sys.stderr, flush=True)
                cohort.compile_ahead(ahead, *(["init"] if any(r.needs_fresh for r in runs) else []), "run_epoch")
            for i, run in enumerate(runs):
                run.begin(progress, ahead.then("init", functools.partial(run_fresh, i)))
            ahead.wait()
            # 4. epochs
            finished = _epochs(cohort, runs, num_epochs, launched, time_limit_s, on_epoch, ahead)
    finally:
        for run in runs:
            run.close()
    return [run.result(finished) for run in runs]


def train(cfg: TrainConfig, *, run_dir: Path | str | None = None, write: bool = True, progress: bool = True,
          on_epoch: OnEpoch | None = None, time_limit_s: float | None = None) -> TrainResult:
    """Train ``cfg`` end to end; write ``config.yaml``, ``metrics.jsonl`` and checkpoints unless ``write`` is false.

    With ``cfg.resume`` it continues that run directory instead (``run_dir`` must then be unset
    or the same; ``wall_s`` goes on from the checkpoint's last row). Raises ``ConfigError``
    before any write or epoch compile if the buffers cannot fit the device or the run cannot
    be resumed, and ``NonFiniteError`` (after logging the rows so far) if a loss or parameter
    is NaN/Inf.

    ``time_limit_s`` bounds this call's wall time (counted from its start, compile included):
    no epoch is started that would end past it, judged by the last epoch's duration (training,
    evaluation and logging; the first epoch's includes its compile, so that guess errs long).
    The run then saves a checkpoint and comes back with ``finished=False``; ``resume``
    continues exactly (runs chained through checkpoints, e.g. to fit a fixed-length GPU job).
    The first epoch always runs, and the final save comes after the limit's check: leave
    a margin for one checkpoint save below a hard limit.
    """
    return _train([cfg], [run_dir], lambda: alone(build_trainer(cfg)), write=write, progress=progress,
                  on_epoch=[on_epoch], time_limit_s=time_limit_s)[0]


def train_cohort(cfgs: Sequence[TrainConfig], *, run_dirs: Sequence[Path | str | None] | None = None,
                 write: bool = True, on_epoch: Sequence[OnEpoch | None] | None = None,
                 time_limit_s: float | None = None) -> list[TrainResult]:
    """Train several runs of one task together, their envs stepped as one batch (``apaa_jax.training.cohort``).

    Each run keeps its own run directory, metrics, checkpoints and evaluation, exactly as
    ``train`` would write them (its rows differ only in the wall-clock and speed fields); resumed
    runs (``resume``) must all continue from the same epoch. Every run is checked before any
    is written. ``time_limit_s`` stops all of them together, each at a checkpoint.
    """
    cfgs = list(cfgs)
    run_dirs = list(run_dirs) if run_dirs is not None else [None] * len(cfgs)
    on_epoch = list(on_epoch) if on_epoch is not None else [None] * len(cfgs)
    if not len(cfgs) == len(run_dirs) == len(on_epoch):
        raise ConfigError(f"cohort: {len(cfgs)} configs, {len(run_dirs)} run directories and "
                          f"{len(on_epoch)} callbacks; give one of each per run")
    return _train(cfgs, run_dirs, lambda: build_cohort(cfgs), write=write, progress=False, on_epoch=on_epoch,
                  time_limit_s=time_limit_s)
