"""Run-directory output: ``metrics.jsonl``, TensorBoard events and a console progress line.

The files' names, and the appends and truncations themselves, are ``apaa_jax.rundir``'s."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from apaa_jax import rundir

__all__ = ["MetricsLogger", "ProcessLog", "ProgressLine"]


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
    (seed indices, per-seed eval returns and value bias), cut back to ``first_epoch`` rows on resume.
    """

    def __init__(self, run_dir: Path, process: int, seeds: list[int], first_epoch: int = 0):
        self.path = rundir.process_log_path(run_dir, process)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.process, self.seeds = process, seeds
        rundir.truncate_lines(self.path, first_epoch)

    def write(self, row: Mapping[str, Any]) -> None:
        shard = dict(epoch=row["epoch"], env_steps=row["env_steps"], process=self.process, seeds=self.seeds)
        shard.update({key: [row[key][i] for i in self.seeds] for key in _PER_SEED_KEYS if key in row})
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
