"""The thin Python loop over jitted epochs: evaluate, log, stop on non-finite values.

``train(cfg)`` is what the CLI and the notebooks call.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
import yaml

from apaa_jax.config import ConfigError, TrainConfig, config_to_dict
from apaa_jax.logger import MetricsLogger, ProgressLine
from apaa_jax.trainer import Trainer, TrainerState, check_memory

__all__ = ["train", "TrainResult", "NonFiniteError", "prepare_run_dir", "default_run_dir"]

# Per-seed training scalars averaged over seeds into each metrics row.
_MEAN_KEYS = ("critic_loss", "actor_loss", "q", "gate", "lam", "k", "logp", "policy_scale", "alpha",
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


def default_run_dir(cfg: TrainConfig) -> Path:
    return Path("runs") / f"{cfg.env}-{cfg.algo}-{time.strftime('%Y%m%d-%H%M%S')}"


def prepare_run_dir(cfg: TrainConfig) -> Path:
    """Create the run directory and write the resolved config; refuse a used one unless ``overwrite``."""
    run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run_dir: {run_dir} exists and is not a directory")
    if run_dir.is_dir() and any(run_dir.iterdir()):
        if not cfg.overwrite:
            raise ConfigError(f"run_dir: {run_dir} already holds a run; pick another run_dir or pass overwrite=true")
        for name in ("metrics.jsonl",):
            (run_dir / name).unlink(missing_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / "config.yaml").open("w") as fh:
        yaml.safe_dump(config_to_dict(dataclasses.replace(cfg, run_dir=str(run_dir))), fh, sort_keys=False)
    return run_dir


def _seed_list(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)]


def _check_finite(summary: dict[str, np.ndarray], env_steps: int) -> None:
    for name in ("critic_loss", "actor_loss"):
        if name in summary and not np.all(np.isfinite(summary[name])):
            raise NonFiniteError(name, env_steps, _seed_list(~np.isfinite(summary[name])))
    if not np.all(summary["params_finite"]):
        raise NonFiniteError("parameters", env_steps, _seed_list(~summary["params_finite"]))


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
          on_epoch: Callable[[dict[str, Any]], None] | None = None) -> TrainResult:
    """Train ``cfg`` end to end; write ``config.yaml`` and ``metrics.jsonl`` unless ``write`` is false.

    Raises ``ConfigError`` before any compile or write if the buffers cannot fit the device,
    and ``NonFiniteError`` (after logging the rows so far) if a loss or parameter is NaN/Inf.
    """
    start = time.perf_counter()
    trainer = Trainer(cfg)
    check_memory(cfg, trainer.env.obs_size, trainer.env.action_size)
    path = None
    if write:
        path = prepare_run_dir(dataclasses.replace(cfg, run_dir=str(run_dir)) if run_dir else cfg)
    logger = MetricsLogger(path, cfg.tensorboard) if path else None
    bar = ProgressLine(cfg.num_epochs * cfg.steps_per_epoch) if progress else None
    rows: list[dict[str, Any]] = []
    state = trainer.init()
    try:
        for epoch in range(cfg.num_epochs):
            t0 = time.perf_counter()
            state, summary = trainer.run_epoch(state)
            summary = jax.device_get(summary)
            train_s = time.perf_counter() - t0
            env_steps = (epoch + 1) * cfg.steps_per_epoch
            _check_finite(summary, env_steps)
            evaluation = jax.device_get(trainer.evaluate(state.agent, trainer.eval_keys(epoch)))
            row = _row(cfg, epoch, env_steps, time.perf_counter() - start, train_s, summary, evaluation)
            rows.append(row)
            if logger:
                logger.write(row)
            if bar:
                bar.update(env_steps, row["env_steps_per_s"], row["eval_return_mean"])
            if on_epoch:
                on_epoch(row)
    finally:
        if bar:
            bar.close()
        if logger:
            logger.close()
    return TrainResult(state=state, rows=rows, run_dir=path, trainer=trainer)


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None
