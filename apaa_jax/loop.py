"""The thin Python loop over jitted epochs: evaluate, log, checkpoint, stop on non-finite values.

``train(cfg)`` is what the CLI and the notebooks call. With ``cfg.resume`` set it continues
that run directory from its newest valid checkpoint (see ``apaa_jax.checkpoint``): the
metrics file is cut back to the rows the checkpoint had seen, and the run then goes on
exactly as the uninterrupted one would have.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
import yaml

from apaa_jax import checkpoint
from apaa_jax.config import ConfigError, TrainConfig, config_to_dict
from apaa_jax.distributed import barrier, is_primary
from apaa_jax.logger import MetricsLogger, ProcessLog, ProgressLine
from apaa_jax.sharding import local_seeds
from apaa_jax.trainer import Trainer, TrainerState, check_memory

__all__ = ["train", "TrainResult", "NonFiniteError", "prepare_run_dir", "default_run_dir"]

# Per-seed training scalars averaged over seeds into each metrics row.
_MEAN_KEYS = ("critic_loss", "actor_loss", "q", "gate", "lam", "k", "logp", "policy_scale", "alpha", "alpha_loss",
              "kl", "train_return")


class NonFiniteError(RuntimeError):
    """A loss or a parameter became NaN or Inf; carries where it happened."""

    def __init__(self, quantity: str, env_steps: int, seeds: list[int]):
        self.quantity, self.env_steps, self.seeds = quantity, env_steps, seeds
        super().__init__(f"non-finite {quantity} in seed(s) {seeds} during the epoch ending at env step "
                         f"{env_steps:,}; stopping (the metrics logged so far are kept)")


@dataclasses.dataclass
class TrainResult:
    state: TrainerState
    rows: list[dict[str, Any]]
    run_dir: Path | None
    trainer: Trainer
    finished: bool = True  # False: stopped early by ``time_limit_s`` after a checkpoint; resume to go on


def default_run_dir(cfg: TrainConfig) -> Path:
    return Path("runs") / f"{cfg.env}-{cfg.algo}-{time.strftime('%Y%m%d-%H%M%S')}"


def prepare_run_dir(cfg: TrainConfig) -> Path:
    """Create the run directory and write the resolved config; refuse a used one unless ``overwrite``.

    With several processes every one checks (so that all refuse together), then process 0
    writes while the others wait.
    """
    run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run_dir: {run_dir} exists and is not a directory")
    used = run_dir.is_dir() and any(run_dir.iterdir())
    if used and not cfg.overwrite:
        raise ConfigError(f"run_dir: {run_dir} already holds a run; pick another run_dir or pass overwrite=true")
    barrier("apaa_jax:run_dir_checked")
    if is_primary():
        if used:
            for name in ("metrics.jsonl",):
                (run_dir / name).unlink(missing_ok=True)
            for name in (checkpoint.CHECKPOINT_DIR, checkpoint.SET_ASIDE_DIR, PROCESS_LOG_DIR):
                shutil.rmtree(run_dir / name, ignore_errors=True)
        run_dir.mkdir(parents=True, exist_ok=True)
        _write_config(run_dir, cfg)
    barrier("apaa_jax:run_dir_ready")
    return run_dir


def _write_config(run_dir: Path, cfg: TrainConfig) -> None:
    with (run_dir / "config.yaml").open("w") as fh:
        yaml.safe_dump(config_to_dict(dataclasses.replace(cfg, run_dir=str(run_dir), resume="")), fh,
                       sort_keys=False)


def _truncate_metrics(run_dir: Path, rows: int) -> None:
    """Keep the first ``rows`` lines of metrics.jsonl, byte for byte (replaced atomically)."""
    path = run_dir / "metrics.jsonl"
    lines = path.read_bytes().split(b"\n")[:rows] if path.is_file() else []
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(b"".join(line + b"\n" for line in lines))
    os.replace(tmp, path)


PROCESS_LOG_DIR = "process_logs"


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

    SPEC §1's head (unsquashed Gaussian, softplus σ with a floor and no ceiling) lets the entropy
    bonus grow σ without bound once the critics stop opposing it: measured on humanoid (paper
    preset, APAA and SAC alike), σ reached ~10^5 and Q ~10^6 within 1,000 updates.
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
        env_steps_per_s=cfg.steps_per_epoch / train_s,
        total_env_steps_per_s=cfg.steps_per_epoch * cfg.num_seeds / train_s,
        learning_iterations=int(summary["learning_iterations"]),
    )
    for key in _MEAN_KEYS:
        if key in summary:
            row[key] = float(np.mean(summary[key]))
    row["train_episodes"] = int(np.sum(summary["train_episodes"]))
    return row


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
    start = launched = time.perf_counter()
    trainer = Trainer(cfg)
    check_memory(cfg, trainer.env.obs_size, trainer.env.action_size, num_devices=trainer.num_devices)
    if run_dir:
        cfg = dataclasses.replace(cfg, run_dir=str(run_dir))
    path, rows, first_epoch, state = None, [], 0, None
    if cfg.resume:
        resumed = checkpoint.resume(cfg, trainer)  # refuses before anything is written
        rows, first_epoch, state = resumed.rows, resumed.meta["epoch"] + 1, resumed.state
        start -= (rows[-1].get("wall_s") or 0.0) if rows else 0.0
        if write:
            path = resumed.run_dir
            barrier("apaa_jax:resume_checked")
            if is_primary():
                _truncate_metrics(path, len(rows))
                _write_config(path, cfg)
                checkpoint.set_aside_after(path, resumed.step)
            barrier("apaa_jax:resume_ready")
    elif write:
        path = prepare_run_dir(cfg)
    if state is None or state.buffer is None:
        fresh = trainer.init()  # seed-sharded over the trainer's devices, as restored arrays are
        if state is not None and first_epoch < cfg.num_epochs:
            print("warning: the checkpoint holds no replay buffers (checkpoint_buffer=false); they restart "
                  "empty, so this resume is not exact", file=sys.stderr)
        state = fresh if state is None else state.replace(buffer=fresh.buffer)
    logger = MetricsLogger(path, cfg.tensorboard) if path and is_primary() else None
    shard_log = (ProcessLog(path / PROCESS_LOG_DIR, jax.process_index(), local_seeds(trainer.mesh, cfg.num_seeds),
                            first_epoch) if path and jax.process_count() > 1 else None)
    saver = checkpoint.Checkpoints(path, cfg.keep_checkpoints) if path else None
    period = _checkpoint_period(cfg)
    bar = (ProgressLine(cfg.num_epochs * cfg.steps_per_epoch, first_steps=first_epoch * cfg.steps_per_epoch)
           if progress and is_primary() else None)
    finished, warned_diverging = True, False
    try:
        for epoch in range(first_epoch, cfg.num_epochs):
            t0 = time.perf_counter()
            state, summary = trainer.run_epoch(state)
            summary = jax.device_get(summary)
            train_s = time.perf_counter() - t0
            env_steps = (epoch + 1) * cfg.steps_per_epoch
            _check_finite(summary, env_steps)
            if not warned_diverging:  # once per run
                warning = _diverging_scale_warning(cfg, summary, env_steps)
                warned_diverging = warning is not None
                if warning and is_primary():
                    print(warning, file=sys.stderr, flush=True)
            evaluation = jax.device_get(trainer.evaluate(state.agent, trainer.eval_keys(epoch)))
            row = _row(cfg, epoch, env_steps, time.perf_counter() - start, train_s, summary, evaluation)
            rows.append(row)
            if logger:
                logger.write(row)
            if shard_log:
                shard_log.write(row)
            now = time.perf_counter()  # would the next epoch, as long as this one, end past the limit?
            out_of_time = _agreed(time_limit_s is not None and epoch + 1 < cfg.num_epochs
                                  and now - launched + (now - t0) > time_limit_s)
            # After the row: a checkpoint's rows are all on disk. Saved synchronously (run_epoch donates the state).
            if saver and ((epoch + 1) % period == 0 or epoch + 1 == cfg.num_epochs or out_of_time):
                saver.save(trainer, state, epoch=epoch, rows=len(rows))
            if bar:
                bar.update(env_steps, row["env_steps_per_s"], row["eval_return_mean"])
            if on_epoch:
                on_epoch(row)
            if out_of_time:
                finished = False
                break
    finally:
        if bar:
            bar.close()
        if logger:
            logger.close()
        if saver:
            saver.close()
    return TrainResult(state=state, rows=rows, run_dir=path, trainer=trainer, finished=finished)
