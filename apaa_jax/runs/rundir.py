"""The run directory: the name of every file in it and every read and write of them, but the
checkpoints' arrays (``apaa_jax.runs.checkpoint``) and the lock itself (``apaa_jax.runs.runlock``).

``RUN_DIR/`` holds

* ``config.yaml``: the resolved config (``config_to_dict``); its presence makes the directory a run;
* ``metrics.jsonl``: one JSON row per evaluation, appended after each epoch;
* ``run.lock``: the one-writer lock (``apaa_jax.runs.runlock``);
* ``checkpoints/<env steps per seed>/``: orbax checkpoints (``apaa_jax.runs.checkpoint``);
* ``corrupt_checkpoints/<step>-<time>/``: damaged checkpoints a resume set aside;
* ``tensorboard/``: TensorBoard events (``tensorboard=true``);
* ``process_logs/process-<i>.jsonl``: each process's own seeds of a multi-process run.

A run takes a directory in one order: the lock, then (``overwrite``) the old run cleared with its
``config.yaml`` first, then the new ``config.yaml`` written last and atomically. A directory is
thus a run, the old one or the new one, or holds no ``config.yaml`` and is no run; bad input is
refused before any of it (``check_run_dir`` only reads). The user's own files in it are kept.
``prepare`` is that order for a new run on every process of it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from apaa_jax.runs import atomic_write
from apaa_jax.config import TrainConfig, config_to_dict
from apaa_jax.runs.distributed import barrier, is_primary
from apaa_jax.core.errors import ConfigError

__all__ = ["CONFIG_NAME", "METRICS_NAME", "LOCK_NAME", "CHECKPOINT_DIR", "SET_ASIDE_DIR", "TENSORBOARD_DIR",
           "PROCESS_LOG_DIR", "RUN_OUTPUTS", "checkpoints_dir", "metrics_path", "tensorboard_dir", "process_log_path",
           "default_run_dir", "check_run_dir", "create", "prepare", "clear", "read_config", "write_config", "read_metrics",
           "read_rows", "append_row", "append_json", "truncate_lines", "truncate_metrics", "set_aside_after"]

CONFIG_NAME = "config.yaml"
METRICS_NAME = "metrics.jsonl"
LOCK_NAME = "run.lock"
CHECKPOINT_DIR = "checkpoints"
SET_ASIDE_DIR = "corrupt_checkpoints"
TENSORBOARD_DIR = "tensorboard"  # cleared by overwrite, or TensorBoard mixes both runs' curves
PROCESS_LOG_DIR = "process_logs"
# What a run writes besides config.yaml and its lock: what ``overwrite`` clears.
RUN_OUTPUTS = (METRICS_NAME, CHECKPOINT_DIR, SET_ASIDE_DIR, PROCESS_LOG_DIR, TENSORBOARD_DIR)


def checkpoints_dir(run_dir: Path | str) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR


def metrics_path(run_dir: Path | str) -> Path:
    return Path(run_dir) / METRICS_NAME


def tensorboard_dir(run_dir: Path | str) -> Path:
    return Path(run_dir) / TENSORBOARD_DIR


def process_log_path(run_dir: Path | str, process: int) -> Path:
    return Path(run_dir) / PROCESS_LOG_DIR / f"process-{process}.jsonl"


# --------------------------------------------------------------------------- taking a directory


def default_run_dir(cfg: TrainConfig) -> Path:
    """``runs/<env>-<algo>-<time>``: where a run without ``run_dir`` writes."""
    return Path("runs") / f"{cfg.env}-{cfg.algo}-{time.strftime('%Y%m%d-%H%M%S')}"


def check_run_dir(cfg: TrainConfig) -> tuple[Path, bool]:
    """The run directory ``cfg`` would write and whether it already holds a run; ConfigError if it
    cannot be used (not a directory, or used and ``overwrite`` is off). Reads only."""
    run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run_dir: {run_dir} exists and is not a directory")
    try:
        used = run_dir.is_dir() and any(p.name != LOCK_NAME for p in run_dir.iterdir())
    except OSError as err:
        raise ConfigError(f"run_dir: cannot read {run_dir} ({err.strerror})") from None
    if used and not cfg.overwrite:
        raise ConfigError(f"run_dir: {run_dir} already holds a run; pick another run_dir or pass overwrite=true")
    return run_dir, used


def clear(run_dir: Path | str) -> None:
    """Remove the run ``run_dir`` holds, its ``config.yaml`` first (then it is no run), and keep
    every other file (the lock, the user's own)."""
    run_dir = Path(run_dir)
    (run_dir / CONFIG_NAME).unlink(missing_ok=True)
    for name in RUN_OUTPUTS:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)


def create(run_dir: Path | str, cfg: TrainConfig, *, used: bool) -> Path:
    """Make ``run_dir`` the run of ``cfg``: the old run cleared if ``used``, the directory made,
    ``config.yaml`` written last. Call ``check_run_dir`` first."""
    run_dir = Path(run_dir)
    if used:
        clear(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_config(run_dir, cfg)
    return run_dir


def prepare(cfg: TrainConfig) -> Path:
    """Create the run directory and write the resolved config; refuse a used one unless ``overwrite``.

    With several processes every one checks (so that all refuse together), then process 0
    writes while the others wait.
    """
    run_dir, used = check_run_dir(cfg)
    barrier("apaa_jax:run_dir_checked")
    if is_primary():
        create(run_dir, cfg, used=used)
    barrier("apaa_jax:run_dir_ready")
    return run_dir


# --------------------------------------------------------------------------- config.yaml


def read_config(run_dir: Path | str, key: str = "resume") -> dict[str, Any]:
    """The nested dict of ``RUN_DIR/config.yaml``; ConfigError naming ``key`` if there is none."""
    path = Path(run_dir) / CONFIG_NAME
    if not path.is_file():
        raise ConfigError(f"{key}: {run_dir} holds no {CONFIG_NAME}, so it is not a run directory")
    try:
        with path.open() as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as err:
        raise ConfigError(f"{key}: {path} is not valid YAML ({err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{key}: {path} is not a mapping of config keys")
    return data


def write_config(run_dir: Path | str, cfg: TrainConfig) -> None:
    """``config.yaml`` of ``cfg`` run in ``run_dir`` (that ``run_dir``, no ``resume``), replaced atomically:
    a kill mid-write must not leave a resume without its config, and a failed write leaves no temporary file
    (``atomic_write``; its OSError names ``config.yaml``)."""
    config = config_to_dict(dataclasses.replace(cfg, run_dir=str(run_dir), resume=""))
    with atomic_write.via_temporary(Path(run_dir) / CONFIG_NAME) as tmp, tmp.open("w") as fh:
        yaml.safe_dump(config, fh, sort_keys=False)


# --------------------------------------------------------------------------- metrics.jsonl


def read_metrics(run_dir: Path | str) -> list[dict[str, Any]]:
    """The rows of ``RUN_DIR/metrics.jsonl`` ([] if there is none). A last line cut off by a kill
    mid-write is left out; a damaged line before it raises ValueError."""
    path = metrics_path(run_dir)
    lines = [line for line in path.read_text().split("\n") if line.strip()] if path.is_file() else []
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break
            raise ValueError(f"{path}: line {i + 1} is not JSON") from None
    return rows


def read_rows(run_dir: Path | str, rows: int) -> list[dict[str, Any]]:
    """The first ``rows`` rows of ``metrics.jsonl`` (those a checkpoint has seen); ConfigError if it has fewer."""
    path = metrics_path(run_dir)
    lines = path.read_bytes().split(b"\n") if path.is_file() else []
    kept = lines[:rows]
    if len(kept) < rows or any(not line.strip() for line in kept):
        raise ConfigError(f"resume: {path} has fewer than the {rows} rows the checkpoint has seen")
    try:
        return [json.loads(line) for line in kept]
    except json.JSONDecodeError as err:
        raise ConfigError(f"resume: {path} is damaged within its first {rows} rows ({err})") from None


def append_json(path: Path, row: dict[str, Any]) -> None:
    """One JSON line at the end of ``path`` (values already JSON-safe)."""
    with atomic_write.naming_errors(path), path.open("a") as fh:
        fh.write(json.dumps(row) + "\n")


def append_row(run_dir: Path | str, row: dict[str, Any]) -> None:
    """One metrics row at the end of ``metrics.jsonl``."""
    append_json(metrics_path(run_dir), row)


def truncate_lines(path: Path, rows: int) -> None:
    """Keep the first ``rows`` lines of ``path``, byte for byte (replaced atomically; made empty if missing)."""
    lines = path.read_bytes().split(b"\n")[:rows] if path.is_file() else []
    atomic_write.write_bytes(path, b"".join(line + b"\n" for line in lines))


def truncate_metrics(run_dir: Path | str, rows: int) -> None:
    """Cut ``metrics.jsonl`` back to its first ``rows`` rows (a torn or later line goes)."""
    truncate_lines(metrics_path(run_dir), rows)


# --------------------------------------------------------------------------- checkpoints set aside


def set_aside_after(run_dir: Path | str, step: int) -> None:
    """Move the checkpoints newer than ``step`` (the damaged ones) to ``RUN_DIR/corrupt_checkpoints``."""
    run_dir = Path(run_dir)
    directory = checkpoints_dir(run_dir)
    for path in sorted(directory.iterdir()) if directory.is_dir() else []:
        if path.name.isdigit() and int(path.name) > step:
            target = run_dir / SET_ASIDE_DIR / f"{path.name}-{time.strftime('%Y%m%d-%H%M%S')}"
            target.parent.mkdir(exist_ok=True)
            shutil.move(str(path), str(target))
            print(f"warning: moved the damaged checkpoint {path} to {target}", file=sys.stderr)
