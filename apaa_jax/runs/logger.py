"""A run's output: its metrics rows (``metrics_row``) into ``metrics.jsonl`` and TensorBoard events,
and the console's lines: the compile line, the CPU-budget note, the progress line and the
end-of-run summary (``run_summary``).

The files' names, and the appends and truncations themselves, are ``apaa_jax.runs.rundir``'s."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import numpy as np

from apaa_jax import envs
from apaa_jax.runs import rundir
from apaa_jax.config import TrainConfig

__all__ = ["MetricsLogger", "ProcessLog", "ProgressLine", "metrics_row", "run_summary", "cpu_budget_note",
           "CPU_BUDGET_STEPS", "COMPILING", "hms"]

# The entries of the trainer's epoch summary that are counts and checks. Every other entry is a per-seed
# training scalar (each metric the algorithm's ``update`` returns, and ``train_return``): a metrics row
# holds its mean over seeds, and its ``per_seed`` holds it seed by seed.
_NOT_SCALARS = ("learning_iterations", "train_episodes", "params_finite")


def metrics_row(cfg: TrainConfig, epoch: int, env_steps: int, wall: float, train_s: float,
                summary: Mapping[str, np.ndarray], evaluation: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The metrics row of epoch index ``epoch`` from its epoch summary and its evaluation (on the host):
    the eval returns and value bias (mean over seeds and per seed), the buffer-state bias where the run
    measures it (``buffer_bias``, each of its figures per seed, and ``buffer_bias_mean``), the speeds over
    ``train_s``, and every training scalar as a mean over seeds and under ``per_seed``."""
    row: dict[str, Any] = dict(
        epoch=epoch,
        env_steps=env_steps,
        wall_s=round(wall, 3),
        eval_return_mean=float(np.mean(evaluation["eval_return"])),
        eval_return=evaluation["eval_return"].tolist(),
        value_bias_mean=_mean_or_none(evaluation["value_bias"]),
        value_bias=evaluation["value_bias"].tolist(),
        value_bias_std=evaluation["value_bias_std"].tolist(),
        value_bias_soft=evaluation["value_bias_soft"].tolist(),
        env_steps_per_s=cfg.steps_per_epoch / train_s,
        total_env_steps_per_s=cfg.steps_per_epoch * cfg.num_seeds / train_s,
        learning_iterations=int(summary["learning_iterations"]),
    )
    if "buffer_bias" in evaluation:  # trainer.buffer_bias_fn's figures, seed by seed
        buffer = evaluation["buffer_bias"]
        row["buffer_bias_mean"] = _mean_or_none(buffer["bias"])
        row["buffer_bias"] = {name: np.asarray(values).tolist() for name, values in buffer.items()}
    scalars = sorted(key for key in summary if key not in _NOT_SCALARS)
    if clash := sorted(set(scalars) & {*row, "per_seed"}):  # a metric must not overwrite the row's own fields
        raise ValueError(f"the algorithm's update returns metric(s) named as a metrics row's fields: {clash}")
    for key in scalars:
        row[key] = float(np.mean(summary[key]))
    # The same scalars seed by seed: a mean over seeds hides switches (Γ, Λ) saturated at different bounds.
    row["per_seed"] = {key: np.asarray(summary[key], dtype=float).reshape(-1).tolist() for key in scalars}
    row["train_episodes"] = int(np.sum(summary["train_episodes"]))
    return row


def _mean_or_none(values: np.ndarray) -> float | None:
    """The mean over seeds of the finite values; None where none is."""
    return float(np.nanmean(values)) if np.any(np.isfinite(values)) else None


def _json_safe(value: Any) -> Any:
    """NaN and Inf become null; numpy scalars and arrays become Python numbers and lists."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    return value


class MetricsLogger:
    """Appends one JSON object per evaluation to ``metrics.jsonl`` and mirrors scalars to TensorBoard."""

    def __init__(self, run_dir: Path, tensorboard: bool = True):
        self.run_dir = Path(run_dir)
        self._writer = None
        if tensorboard:
            try:
                from tensorboardX import SummaryWriter
            except ImportError:  # pragma: no cover - tensorboardX ships with brax
                print("warning: tensorboardX is not installed; no TensorBoard events", file=sys.stderr)
            else:
                self._writer = SummaryWriter(str(rundir.tensorboard_dir(run_dir)))

    def write(self, row: Mapping[str, Any]) -> None:
        row = _json_safe(dict(row))
        rundir.append_row(self.run_dir, row)
        if self._writer is not None:
            step = row["env_steps"]
            for key, value in row.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "env_steps":
                    self._writer.add_scalar(key, value, step)
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


# Per-seed fields of a metrics row that a process's own log keeps for its seeds.
_PER_SEED_KEYS = ("eval_return", "value_bias", "value_bias_std", "value_bias_soft")


class ProcessLog:
    """One process's shard of a multi-process run: ``process-<i>.jsonl`` with its own seeds' values.

    Process 0 writes every seed into ``metrics.jsonl``; this file is each process's own record
    (seed indices, per-seed eval returns and value bias, and the buffer-state bias where measured), cut back
    to ``first_epoch`` rows on resume.
    """

    def __init__(self, run_dir: Path, process: int, seeds: list[int], first_epoch: int = 0):
        self.path = rundir.process_log_path(run_dir, process)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.process, self.seeds = process, seeds
        rundir.truncate_lines(self.path, first_epoch)

    def write(self, row: Mapping[str, Any]) -> None:
        shard = dict(epoch=row["epoch"], env_steps=row["env_steps"], process=self.process, seeds=self.seeds)
        shard.update({key: [row[key][i] for i in self.seeds] for key in _PER_SEED_KEYS if key in row})
        if "buffer_bias" in row:
            shard["buffer_bias"] = {name: [values[i] for i in self.seeds] for name, values in row["buffer_bias"].items()}
        rundir.append_json(self.path, _json_safe(shard))


class ProgressLine:
    """``[#####.....] 40%  12,000/30,000 steps  1,234 steps/s  ETA 0:00:15  return -812.3`` on stderr.

    On a terminal (``stream.isatty()``) the line is redrawn in place (``\\r``) and ``close`` ends it
    with a newline; anywhere else (a log file, a pipe) each update is a line of its own.

    The ETA leaves out the first epoch this process ran, whose random warm-up steps make no
    updates: from the second update on it is (wall time since the first update) / (steps
    since then) x steps left, evaluation, logging and checkpoints included. At the first update
    it comes from that epoch's own training time (``train_s``, its compile excluded) spread
    over its steps past ``warmup_steps`` only (the random steps counted as free, so it errs
    long); ``?`` if that epoch was all warm-up or ``train_s`` is not given.
    """

    def __init__(self, total_steps: int, stream=None, width: int = 24, first_steps: int = 0,
                 warmup_steps: int = 0, clock: Callable[[], float] = time.perf_counter):
        self.total = total_steps
        self.first = first_steps  # steps done before this process started (a resumed run)
        self.warmup = warmup_steps
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.clock = clock
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.mark: tuple[float, int] | None = None  # (clock, steps) at the first update: its epoch's end
        self._drawn = 0  # length of the line on screen (tty), padded over when a shorter one replaces it

    def eta(self, steps: int, train_s: float | None = None) -> float:
        """Seconds left after ``steps`` (NaN when unknown); the first call sets the mark."""
        now, left = self.clock(), self.total - steps
        if self.mark is None:
            self.mark = (now, steps)
            learning = steps - max(self.first, min(self.warmup, steps))  # this epoch's steps past the warm-up
            return train_s * left / learning if train_s is not None and learning > 0 else float("nan")
        since, steps_then = self.mark
        done = steps - steps_then
        return (now - since) * left / done if done > 0 else float("nan")

    def update(self, steps: int, steps_per_s: float, last_return: float | None, train_s: float | None = None) -> None:
        frac = min(steps / self.total, 1.0)
        filled = int(frac * self.width)
        eta = self.eta(steps, train_s)
        eta_text = hms(eta) if math.isfinite(eta) else "?"
        ret = "?" if last_return is None or not math.isfinite(last_return) else f"{last_return:,.1f}"
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {frac:4.0%}  {steps:,}/{self.total:,} steps  "
                f"{steps_per_s:,.0f} steps/s  ETA {eta_text}  return {ret}")
        if self.tty:
            self.stream.write("\r" + line.ljust(self._drawn))
            self._drawn = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line on screen (a terminal's); a later ``update`` starts a new one. Called before
        another message is printed mid-run, so that it does not run on from the progress line."""
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = 0


def hms(seconds: float) -> str:
    """``H:MM:SS`` of a duration, rounded to the second (hours past 24 kept: ``27:03:00``)."""
    seconds = max(0, round(seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


# Printed when the compiles start: nothing else is printed while XLA compiles (minutes on a cold CPU cache).
COMPILING = "compiling the training programs (minutes on a CPU the first time; cached on disk after) ..."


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


def run_summary(result: Any, cfg: TrainConfig | None = None) -> str:
    """The few lines that end a run (the CLI prints them): how far it got and in how long, its best and
    final evaluation return (means over seeds), its training speed, its run directory and how to
    watch its policy; a run stopped by the time limit says how to go on, one whose policy scale
    diverged says so. ``result``: a ``loop.TrainResult``; ``cfg``: its config (``result.trainer.cfg``
    unless given).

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
        if cfg.env in envs.MJX_ENV_NAMES:
            lines.append(f"  watch the policy: python -m apaa_jax.render run_dir={run_dir} out=policy.html")
        else:
            lines.append(f"  ({cfg.env} has no renderer; an MJX task such as env=hopper can be watched with "
                         f"python -m apaa_jax.render)")
    return "\n".join(lines)
