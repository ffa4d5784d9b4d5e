"""The thin Python loop over jitted epochs: evaluate, log, checkpoint, stop on non-finite values.

``train(cfg)`` is what the CLI and the notebooks call. With ``cfg.resume`` set it continues
that run directory from its newest valid checkpoint (the rules: ``apaa_jax.resume``): the
metrics file is cut back to the rows the checkpoint had seen, and the run then goes on
exactly as the uninterrupted one would have. The run directory's files are ``apaa_jax.rundir``'s.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from apaa_jax import checkpoint, resume, rundir, runlock, signals
from apaa_jax.cohort import Cohort
from apaa_jax.compile_ahead import CompileAhead
from apaa_jax.config import TrainConfig
from apaa_jax.distributed import barrier, is_primary
from apaa_jax.envs import MJX_ENV_NAMES
from apaa_jax.errors import ConfigError, NonFiniteError
from apaa_jax.logger import MetricsLogger, ProcessLog, ProgressLine, hms
from apaa_jax.sharding import local_seeds
from apaa_jax.trainer import Trainer, TrainerState, check_run_memory

__all__ = ["train", "train_cohort", "TrainResult", "NonFiniteError", "prepare_run_dir", "run_summary", "cpu_budget_note",
           "CPU_BUDGET_STEPS"]

# The entries of the trainer's epoch summary that are counts and checks. Every other entry is a per-seed
# training scalar (each metric the algorithm's ``update`` returns, and ``train_return``): a metrics row
# holds its mean over seeds, and its ``per_seed`` holds it seed by seed.
_NOT_SCALARS = ("learning_iterations", "train_episodes", "params_finite")


@dataclasses.dataclass
class TrainResult:
    state: TrainerState
    rows: list[dict[str, Any]]
    run_dir: Path | None
    trainer: Trainer
    finished: bool = True  # False: stopped early by ``time_limit_s`` after a checkpoint; resume to go on
    diverged: bool = False  # some seed's policy scale σ passed DIVERGING_SCALE (warned once, during the run)


# Env steps in all (per seed x seeds, those still to run) above which a run on a CPU gets a note that its
# budget is GPU-sized: the 20,000-step pendulum demo (one seed) takes minutes on two CPU cores, while
# e.g. humanoid's 3,145,728 steps per seed take hours there.
CPU_BUDGET_STEPS = 500_000


def cpu_budget_note(cfg: TrainConfig, *, first_epoch: int = 0, backend: str | None = None) -> str | None:
    """One line saying that ``cfg``'s budget is sized for a GPU when it runs on a CPU (``backend``,
    ``jax.default_backend()`` unless given) and the env steps it has left, over all seeds,
    exceed ``CPU_BUDGET_STEPS``; else None. ``first_epoch``: where a resumed run goes on."""
    backend = jax.default_backend() if backend is None else backend
    left = max(0, cfg.num_epochs - first_epoch) * cfg.steps_per_epoch
    if backend != "cpu" or left * cfg.num_seeds <= CPU_BUDGET_STEPS:
        return None
    seeds = f" x {cfg.num_seeds} seeds" if cfg.num_seeds > 1 else ""
    still = f", {left:,} of them still to run" if first_epoch else ""
    return (f"note: this budget ({cfg.total_steps:,} env steps per seed{seeds}{still}) is sized for a GPU; on this "
            f"CPU it takes hours (the progress line's ETA follows the first evaluations). For a small job: python -m apaa_jax.train "
            f"(pendulum, a few minutes) or set total_steps=...")


def _finite(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def _return_text(value: float | None) -> str:
    return "nan" if value is None else f"{value:,.1f}"


def run_summary(result: "TrainResult", cfg: TrainConfig | None = None) -> str:
    """The few lines that end a run (the CLI prints them): how far it got and in how long, its best and
    final evaluation return (means over seeds), its training speed, its run directory and how to
    watch its policy; a run stopped by the time limit says how to go on, one whose policy scale
    diverged says so. ``cfg``: the run's config (``result.trainer.cfg`` unless given).

    The speed is env steps over the epochs' training time (``env_steps_per_s`` of each row: compile,
    evaluation and checkpoints left out), over every epoch in ``result.rows`` (a resumed run's
    earlier launches included); the wall time is the last row's ``wall_s``, which a resumed run
    carries on from its checkpoint.
    """
    cfg = result.trainer.cfg if cfg is None else cfg
    rows, run_dir = result.rows, result.run_dir
    if not rows:
        lines = ["done: no epoch ran"]
    else:
        last = rows[-1]
        steps, planned = int(last["env_steps"]), cfg.num_epochs * cfg.steps_per_epoch
        seeds = f" ({cfg.num_seeds} seeds)" if cfg.num_seeds > 1 else ""
        wall = _finite(last.get("wall_s"))
        took = f" in {hms(wall)}" if wall is not None else ""
        head = (f"done: {steps:,} env steps per seed{seeds}{took}" if result.finished else
                f"stopped by the time limit at {steps:,} of {planned:,} env steps per seed{seeds}{took}")
        lines = [head + (" (counting the launches it resumed)" if cfg.resume else "")]
        returns = [(_finite(row.get("eval_return_mean")), int(row["env_steps"])) for row in rows]
        scored = [(value, at) for value, at in returns if value is not None]
        final = returns[-1][0]
        over = f" (mean over {cfg.num_seeds} seeds)" if cfg.num_seeds > 1 else ""
        if scored:
            best, best_at = max(scored, key=lambda pair: pair[0])  # the first of equal bests
            lines.append(f"  eval return: best {_return_text(best)} at {best_at:,} env steps, "
                         f"final {_return_text(final)}{over}")
        else:
            lines.append("  eval return: no finite evaluation")
        rates = [rate for rate in (_finite(row.get("env_steps_per_s")) for row in rows) if rate]
        if rates:
            rate = len(rates) / sum(1 / r for r in rates)  # every epoch has steps_per_epoch steps: total / total time
            in_all = f", {rate * cfg.num_seeds:,.0f} over all {cfg.num_seeds} seeds" if cfg.num_seeds > 1 else ""
            lines.append(f"  speed: {rate:,.0f} env steps/s per seed{in_all} (training time: compile and "
                         f"evaluation left out)")
    if result.diverged:
        lines.append("  warning: the policy scale σ diverged during this run (see the warning above); its returns "
                     "are not those of a working policy")
    if run_dir is not None:
        lines.append(f"  run directory: {run_dir}")
        if not result.finished:
            lines.append(f"  go on from its checkpoint: python -m apaa_jax.train resume={run_dir}")
        if cfg.env in MJX_ENV_NAMES:
            lines.append(f"  watch the policy: python -m apaa_jax.render run_dir={run_dir} out=policy.html")
        else:
            lines.append(f"  ({cfg.env} has no renderer; an MJX task such as env=hopper can be watched with "
                         f"python -m apaa_jax.render)")
    return "\n".join(lines)


def prepare_run_dir(cfg: TrainConfig) -> Path:
    """Create the run directory and write the resolved config; refuse a used one unless ``overwrite``.

    With several processes every one checks (so that all refuse together), then process 0
    writes while the others wait.
    """
    run_dir, used = rundir.check_run_dir(cfg)
    barrier("apaa_jax:run_dir_checked")
    if is_primary():
        rundir.create(run_dir, cfg, used=used)
    barrier("apaa_jax:run_dir_ready")
    return run_dir


def _agreed(flag: bool) -> bool:
    """Process 0's ``flag`` on every process (a decision all of them must take together)."""
    if jax.process_count() == 1:
        return flag
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.bool_(flag)))


def _checkpoint_period(cfg: TrainConfig) -> int:
    """Epochs between checkpoints: ``checkpoint_every`` rounded up to whole epochs; 0 = only the last."""
    return math.ceil(cfg.checkpoint_every / cfg.steps_per_epoch) if cfg.checkpoint_every else cfg.num_epochs


def _seed_list(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)]


def _check_finite(summary: dict[str, np.ndarray], env_steps: int) -> None:
    for name in ("critic_loss", "actor_loss"):
        if name in summary and not np.all(np.isfinite(summary[name])):
            raise NonFiniteError(name, env_steps, _seed_list(~np.isfinite(summary[name])))
    if not np.all(summary["params_finite"]):
        raise NonFiniteError("parameters", env_steps, _seed_list(~summary["params_finite"]))


# Actions live in [-1, 1]: a policy scale this large means the Gaussian head's σ is running away.
DIVERGING_SCALE = 100.0


def _diverging_scale_warning(cfg: TrainConfig, summary: dict[str, np.ndarray], env_steps: int) -> str | None:
    """A one-line warning when some seed's mean policy scale σ_θ(s) passed ``DIVERGING_SCALE``, else None.

    The paper's literal head (``agent.squash=false``: unsquashed Gaussian, softplus σ with a floor
    and no ceiling) lets the entropy bonus grow σ without bound once the critics stop opposing it
    (docs/algorithm.md#the-policy-head; measurements in docs/results.md).
    """
    scale = summary.get("policy_scale")
    if scale is None:
        return None
    big = np.asarray(scale) > DIVERGING_SCALE
    if not big.any():
        return None
    fix = ("agent.squash=true (the tanh-squashed head) bounds it" if not cfg.agent.squash
           else "lower agent.alpha or the learning rates")
    return (f"warning: policy scale σ reached {float(np.max(scale)):.3g} in seed(s) {_seed_list(big)} by env step "
            f"{env_steps:,} (actions are in [-1, 1]): the policy is diverging; {fix}")


def _rows_diverged(rows: Sequence[dict[str, Any]]) -> bool:
    """Did some seed's policy scale pass ``DIVERGING_SCALE`` in ``rows`` (a resumed run's rows read back
    from metrics.jsonl included, where a NaN is null)?"""
    for row in rows:
        scales = (row.get("per_seed") or {}).get("policy_scale") or []
        if any(s is not None and s > DIVERGING_SCALE for s in scales):
            return True
    return False


def _row(cfg: TrainConfig, epoch: int, env_steps: int, wall: float, train_s: float,
         summary: dict[str, np.ndarray], evaluation: dict[str, np.ndarray]) -> dict[str, Any]:
    row: dict[str, Any] = dict(
        epoch=epoch,
        env_steps=env_steps,
        wall_s=round(wall, 3),
        eval_return_mean=float(np.mean(evaluation["eval_return"])),
        eval_return=evaluation["eval_return"].tolist(),
        value_bias_mean=float(np.nanmean(evaluation["value_bias"])) if np.any(np.isfinite(evaluation["value_bias"]))
        else None,
        value_bias=evaluation["value_bias"].tolist(),
        value_bias_std=evaluation["value_bias_std"].tolist(),
        value_bias_soft=evaluation["value_bias_soft"].tolist(),
        env_steps_per_s=cfg.steps_per_epoch / train_s,
        total_env_steps_per_s=cfg.steps_per_epoch * cfg.num_seeds / train_s,
        learning_iterations=int(summary["learning_iterations"]),
    )
    scalars = sorted(key for key in summary if key not in _NOT_SCALARS)
    if clash := sorted(set(scalars) & {*row, "per_seed"}):  # a metric must not overwrite the row's own fields
        raise ValueError(f"the algorithm's update returns metric(s) named as a metrics row's fields: {clash}")
    for key in scalars:
        row[key] = float(np.mean(summary[key]))
    # The same scalars seed by seed: a mean over seeds hides switches (Γ, Λ) saturated at different bounds.
    row["per_seed"] = {key: np.asarray(summary[key], dtype=float).reshape(-1).tolist() for key in scalars}
    row["train_episodes"] = int(np.sum(summary["train_episodes"]))
    return row


class _Run:
    """One run's side of the epoch loop: its run directory, metrics rows, checkpoints and progress.

    Built in two steps so that several runs trained together (``train_cohort``) are all checked
    before any is written: the constructor only reads (a resume's checkpoint, the run directory's
    state) and raises ``ConfigError``; ``begin`` writes the directory and opens the logs.
    """

    def __init__(self, cfg: TrainConfig, trainer: Trainer, *, run_dir: Path | str | None, write: bool,
                 start: float):
        if run_dir or (write and not cfg.run_dir and not cfg.resume):  # fixed now: the default is timestamped
            cfg = dataclasses.replace(cfg, run_dir=str(run_dir or rundir.default_run_dir(cfg)))
        self.cfg, self.trainer, self.write, self.start = cfg, trainer, write, start
        self.path, self.rows, self.first_epoch, self.state, self.resumed = None, [], 0, None, None
        self.lock = None
        if write and is_primary():  # a live writer's directory is refused first, naming its pid (process 0
            # holds the lock for all processes of a run, so the others must not see it as another writer's)
            runlock.check_unlocked(cfg.resume or cfg.run_dir, "resume" if cfg.resume else "run_dir")
        if cfg.resume:
            self.resumed = resume.resume(cfg, trainer)  # refuses before anything is written
            self.rows, self.first_epoch, self.state = self.resumed.rows, self.resumed.first_epoch, self.resumed.state
            self.start -= (self.rows[-1].get("wall_s") or 0.0) if self.rows else 0.0
        elif write:
            rundir.check_run_dir(cfg)
        self.logger = self.shard_log = self.saver = self.bar = None
        self.warned_diverging = False
        self.train_s = None  # the last epoch's training time, for the progress line's first ETA

    @property
    def diverged(self) -> bool:
        return self.warned_diverging or _rows_diverged(self.rows)

    def take_lock(self) -> None:
        """Hold the run directory's lock (``apaa_jax.runlock``) until ``close``; ConfigError if another holds it."""
        if self.write and is_primary():
            where = self.resumed.run_dir if self.resumed is not None else Path(self.cfg.run_dir)
            self.lock = runlock.RunLock(where, "resume" if self.resumed is not None else "run_dir")

    @property
    def needs_fresh(self) -> bool:
        """Does ``begin`` need a fresh state (a new run, or a checkpoint without its buffers)?"""
        return self.state is None or self.state.buffer is None

    def begin(self, progress: bool, fresh: Callable[[], TrainerState]) -> None:
        """Write the run directory (or cut a resumed one back to its checkpoint), fill in a state
        that needs it from ``fresh()``, and open the metrics, checkpoints and progress line."""
        cfg = self.cfg
        if self.resumed is not None and self.write:
            self.path = self.resumed.run_dir
            if is_primary():
                print(f"resuming from the checkpoint at {self.resumed.step:,} env steps per seed: "
                      f"{rundir.checkpoints_dir(self.path) / str(self.resumed.step)}", file=sys.stderr, flush=True)
            barrier("apaa_jax:resume_checked")
            if is_primary():
                resume.continue_in(self.resumed, cfg)
            barrier("apaa_jax:resume_ready")
        elif self.write:
            self.path = prepare_run_dir(cfg)
        if self.needs_fresh:
            new = fresh()
            if self.state is not None and self.first_epoch < cfg.num_epochs:
                print("warning: the checkpoint holds no replay buffers (checkpoint_buffer=false); they restart "
                      "empty, so this resume is not exact", file=sys.stderr)
            self.state = new if self.state is None else self.state.replace(buffer=new.buffer)
        path = self.path
        self.logger = MetricsLogger(path, cfg.tensorboard) if path and is_primary() else None
        self.shard_log = (ProcessLog(path, jax.process_index(),
                                     local_seeds(self.trainer.mesh, cfg.num_seeds), self.first_epoch)
                          if path and jax.process_count() > 1 else None)
        self.saver = checkpoint.Checkpoints(path, cfg.keep_checkpoints) if path else None
        self.bar = (ProgressLine(cfg.num_epochs * cfg.steps_per_epoch, first_steps=self.first_epoch * cfg.steps_per_epoch,
                                 warmup_steps=cfg.warmup_steps)
                    if progress and is_primary() else None)

    def record(self, epoch: int, summary: dict[str, Any], train_s: float) -> dict[str, Any]:
        """After an epoch (``summary`` on the host): the non-finite guard, the divergence warning,
        the evaluation and its row."""
        cfg, trainer = self.cfg, self.trainer
        env_steps = (epoch + 1) * cfg.steps_per_epoch
        _check_finite(summary, env_steps)
        if not self.warned_diverging:  # once per run
            warning = _diverging_scale_warning(cfg, summary, env_steps)
            self.warned_diverging = warning is not None
            if warning and is_primary():
                if self.bar:
                    self.bar.close()  # a terminal's progress line ends first
                print(warning, file=sys.stderr, flush=True)
        evaluation = jax.device_get(trainer.evaluate(self.state.agent, trainer.eval_keys(epoch)))
        row = _row(cfg, epoch, env_steps, time.perf_counter() - self.start, train_s, summary, evaluation)
        self.rows.append(row)
        self.train_s = train_s
        if self.logger:
            self.logger.write(row)
        if self.shard_log:
            self.shard_log.write(row)
        return row

    def finish_epoch(self, epoch: int, row: dict[str, Any], stopping: bool,
                     on_epoch: Callable[[dict[str, Any]], None] | None) -> None:
        """After the row: a checkpoint's rows are all on disk. Saved synchronously (run_epoch donates the state)."""
        if self.saver and ((epoch + 1) % _checkpoint_period(self.cfg) == 0 or epoch + 1 == self.cfg.num_epochs
                           or stopping):
            resume.save(self.saver, self.trainer, self.state, epoch=epoch, rows=len(self.rows))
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


def _out_of_time(time_limit_s: float | None, launched: float, epoch_started: float, epoch: int,
                 num_epochs: int) -> bool:
    """Would the next epoch, as long as this one, end past the limit? (All processes decide together.)"""
    now = time.perf_counter()
    return _agreed(time_limit_s is not None and epoch + 1 < num_epochs
                   and now - launched + (now - epoch_started) > time_limit_s)


def _epochs(runs: Sequence[_Run], run_epoch: Callable, num_epochs: int, launched: float,
            time_limit_s: float | None, on_epoch: Sequence[Callable[[dict[str, Any]], None] | None],
            ahead: CompileAhead, during_first_epoch: Callable[[], None]) -> bool:
    """The epoch loop of ``runs`` trained by one jitted ``run_epoch`` (tuple of states -> tuple of
    states and of summaries), from their common first epoch; False if the time limit stopped it.

    ``during_first_epoch`` runs once the first epoch is dispatched (the device computes it
    meanwhile): it submits the evaluation's compile to ``ahead``, waited for before evaluating."""
    for epoch in range(runs[0].first_epoch, num_epochs):
        t0 = time.perf_counter()
        states, summaries = run_epoch(tuple(r.state for r in runs))
        if epoch == runs[0].first_epoch:
            during_first_epoch()
        summaries = jax.device_get(summaries)  # waits for the epoch: train_s is its compute, not its dispatch
        train_s = time.perf_counter() - t0
        ahead.wait()
        rows = []
        for run, state, summary in zip(runs, states, summaries):
            run.state = state
            rows.append(run.record(epoch, summary, train_s))
        stopping = _out_of_time(time_limit_s, launched, t0, epoch, num_epochs)
        stopping = stopping or (epoch + 1 < num_epochs and _agreed(signals.stop_requested()))  # SIGTERM/SIGINT
        for run, row, callback in zip(runs, rows, on_epoch):
            run.finish_epoch(epoch, row, stopping, callback)
        if stopping:
            return False
    return True


class _Alone:
    """One ``Trainer`` seen as a cohort of one: ``init``, ``run_epoch`` and ``compile_ahead`` over
    tuples of states, as ``apaa_jax.cohort.Cohort`` has them."""

    def __init__(self, trainer: Trainer):
        self.trainer = trainer

    def init(self) -> tuple[TrainerState]:
        return (self.trainer.init(),)

    def run_epoch(self, states: tuple[TrainerState]):
        state, summary = self.trainer.run_epoch(states[0])
        return (state,), (summary,)

    def compile_ahead(self, ahead: CompileAhead, *programs: str, prefix: str = "") -> None:
        self.trainer.compile_ahead(ahead, *programs, prefix=prefix)


# Printed when the compiles start: nothing else is printed while XLA compiles (minutes on a cold CPU cache).
COMPILING = "compiling the training programs (minutes on a CPU the first time; cached on disk after) ..."


def _launch_and_train(programs: _Alone | Cohort, runs: Sequence[_Run], num_epochs: int, launched: float,
                      time_limit_s: float | None, on_epoch: Sequence[Callable[[dict[str, Any]], None] | None],
                      progress: bool) -> bool:
    """Launch ``runs`` (checked, not yet begun) trained by ``programs``' one epoch program, train
    them to ``num_epochs`` and close them; False if the time limit stopped them.

    The compiles overlap (``apaa_jax.compile_ahead``): init (only if some run needs a fresh state;
    one init serves all) and the epoch compile at once while the run directories are written,
    and every run's evaluation compiles during the first epoch."""
    fresh: list[TrainerState] = []

    def run_fresh(i: int) -> TrainerState:
        if not fresh:
            fresh.extend(programs.init())
        return fresh[i]

    try:
        for run in runs:
            run.take_lock()
        with CompileAhead() as ahead:
            if runs[0].first_epoch < num_epochs:
                if progress and is_primary():
                    print(COMPILING, file=sys.stderr, flush=True)
                programs.compile_ahead(ahead, *(["init"] if any(r.needs_fresh for r in runs) else []), "run_epoch")
            for i, run in enumerate(runs):
                run.begin(progress, ahead.then("init", functools.partial(run_fresh, i)))
            ahead.wait()
            return _epochs(runs, programs.run_epoch, num_epochs, launched, time_limit_s, on_epoch, ahead,
                           lambda: [r.trainer.compile_ahead(ahead, "evaluate", prefix=f"{i}:")
                                    for i, r in enumerate(runs)])
    finally:
        for run in runs:
            run.close()


def train(cfg: TrainConfig, *, run_dir: Path | str | None = None, write: bool = True, progress: bool = True,
          on_epoch: Callable[[dict[str, Any]], None] | None = None,
          time_limit_s: float | None = None) -> TrainResult:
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
    launched = time.perf_counter()
    trainer = Trainer(cfg)
    check_run_memory(trainer)
    run = _Run(cfg, trainer, run_dir=run_dir, write=write, start=launched)
    note = cpu_budget_note(cfg, first_epoch=run.first_epoch) if progress and is_primary() else None
    if note:
        print(note, file=sys.stderr, flush=True)

    finished = _launch_and_train(_Alone(trainer), [run], cfg.num_epochs, launched, time_limit_s, [on_epoch],
                                 progress)
    return TrainResult(state=run.state, rows=run.rows, run_dir=run.path, trainer=trainer, finished=finished,
                       diverged=run.diverged)


def train_cohort(cfgs: Sequence[TrainConfig], *, run_dirs: Sequence[Path | str | None] | None = None,
                 write: bool = True, on_epoch: Sequence[Callable[[dict[str, Any]], None] | None] | None = None,
                 time_limit_s: float | None = None) -> list[TrainResult]:
    """Train several runs of one task together, their envs stepped as one batch (``apaa_jax.cohort``).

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
    launched = time.perf_counter()
    cohort = Cohort(cfgs)
    for cfg, member in zip(cfgs, cohort.members):  # each its share of the device
        check_run_memory(member, fraction=0.8 / len(cfgs))
    runs = [_Run(cfg, member, run_dir=d, write=write, start=launched)
            for cfg, member, d in zip(cfgs, cohort.members, run_dirs)]
    if len({r.first_epoch for r in runs}) > 1:
        raise ConfigError(f"resume: the runs of a cohort must continue from one epoch; their checkpoints are at "
                          f"epochs {[r.first_epoch for r in runs]}")
    finished = _launch_and_train(cohort, runs, cfgs[0].num_epochs, launched, time_limit_s, on_epoch, progress=False)
    return [TrainResult(state=r.state, rows=r.rows, run_dir=r.path, trainer=r.trainer, finished=finished,
                        diverged=r.diverged)
            for r in runs]
