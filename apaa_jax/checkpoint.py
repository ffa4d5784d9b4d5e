"""Checkpoints of a run directory (orbax) and the rules for resuming one.

``RUN_DIR/checkpoints/<env steps per seed>/`` holds three orbax items:

* ``state``: every array of the ``TrainerState`` but the replay buffers: parameters, targets,
  optimiser states, counters, env states, loop keys, ``env_steps``;
* ``buffer``: the replay buffers (left out when ``checkpoint_buffer=false``);
* ``meta``: JSON with the epoch index, the metrics rows written, the env steps, the config,
  signatures of the state's layout and tree and a checksum of every saved array.

Saves are synchronous. ``run_epoch`` donates the state, so the next epoch overwrites the
buffers in place, and on CPU the host view orbax would write from asynchronously *is* that
device memory. Orbax writes a checkpoint into ``<step>.orbax-checkpoint-tmp`` and renames it
once it is complete, so a save cut off half-way is never listed (a writing ``Checkpoints``
removes such leftovers, whose name a new save of that step would reuse), and it deletes old
checkpoints only after the new one is finalized. The checksum catches files damaged after
that, also single flipped bits that tensorstore reads back silently: ``restore_newest``
warns about such a checkpoint and falls back to an older one; a resumed run then moves it
to ``RUN_DIR/corrupt_checkpoints``.

Restoring goes into ``trainer.abstract_state`` (the traced shapes of ``init``) for the asked config,
so shapes and dtypes are checked and static fields come from the current config. No
pickle anywhere: arrays go through orbax, the rest is JSON, and YAML is read with
``yaml.safe_load``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import yaml

from apaa_jax.config import TrainConfig, config_from_dict, config_to_dict
from apaa_jax.errors import ConfigError, CorruptCheckpoint, DiskError
from apaa_jax.faults import disk_error, short
from apaa_jax.sharding import host_value
from apaa_jax.trainer import Trainer, TrainerState

__all__ = ["Checkpoints", "Resumed", "CorruptCheckpoint", "COSMETIC_FIELDS", "load_run_config",
           "resume_config", "config_differences", "resume", "read_rows", "set_aside_after", "has_checkpoint",
           "check_same_config"]

CHECKPOINT_DIR = "checkpoints"
SET_ASIDE_DIR = "corrupt_checkpoints"
FORMAT = 1
# A run stopped before its first checkpoint has nothing to continue from.
NO_CHECKPOINT_ADVICE = (" (the run stopped before its first checkpoint); start it again with the same "
                        "settings and overwrite=true")

# Fields a resumed run may change: they do not change what an epoch computes.
COSMETIC_FIELDS = frozenset({"run_dir", "overwrite", "tensorboard", "resume", "checkpoint_every",
                             "keep_checkpoints", "checkpoint_buffer", "total_steps", "devices"})


# --------------------------------------------------------------------------- configs


def _flat(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + str(key)] = list(value) if isinstance(value, tuple) else value
    return out


def load_run_config(run_dir: Path | str) -> dict[str, Any]:
    """The nested dict of ``RUN_DIR/config.yaml``; ConfigError if there is none."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"resume: {run_dir} holds no config.yaml, so it is not a run directory")
    try:
        with path.open() as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as err:
        raise ConfigError(f"resume: {path} is not valid YAML ({err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"resume: {path} is not a mapping of config keys")
    return data


def resume_config(overrides: Mapping[str, Any]) -> TrainConfig:
    """The config of ``overrides["resume"]``'s config.yaml with ``overrides`` (dotted keys) on top.

    The saved ``run_dir`` is dropped: the run continues where it is now, also if it was moved.
    """
    from apaa_jax.config import _check_path

    _check_path("resume", str(overrides["resume"]))  # before the filesystem is asked: ENAMETOOLONG
    saved = _flat(load_run_config(overrides["resume"]))
    return config_from_dict({**saved, "run_dir": ""}, _flat(overrides))


def config_differences(saved: Mapping[str, Any], asked: Mapping[str, Any]) -> list[str]:
    """``key (saved X, asked Y)`` for every field outside ``COSMETIC_FIELDS`` whose values differ."""
    saved = _flat(config_to_dict(config_from_dict(saved)))  # defaults filled in, types normalised
    asked = _flat(asked)
    return [f"{key} (saved {saved[key]!r}, asked {asked.get(key)!r})" for key in saved
            if key not in COSMETIC_FIELDS and saved[key] != asked.get(key)]


def check_same_config(run_dir: Path | str, cfg: TrainConfig, name: str) -> None:
    """ConfigError naming ``name`` if ``run_dir`` was run with a config that computes otherwise than ``cfg``."""
    differ = config_differences(load_run_config(run_dir), config_to_dict(cfg))
    if differ:
        raise ConfigError(f"{name}: {run_dir} was run with another config ({'; '.join(differ)}); "
                          f"use another --name or the same settings")


def _describe(cfg: TrainConfig, trainer: Trainer) -> str:
    return (f"env={cfg.env} algo={cfg.algo} (obs {trainer.env.obs_size}, action {trainer.env.action_size}), "
            f"hidden_sizes={','.join(map(str, cfg.agent.hidden_sizes))}, num_seeds={cfg.num_seeds}, "
            f"num_envs={cfg.num_envs}, buffer_size={cfg.buffer_size}")


def _layout_mismatch(path: Path, meta: Mapping[str, Any], trainer: Trainer) -> str | None:
    """Why checkpoint ``path`` cannot restore into ``trainer``, or None if it can: the config it was
    written for, or, where that reads the same, the state layout of another apaa_jax version (a leaf
    added or reshaped: ``layout``; an empty field added or dropped, which holds no leaf but changes
    the tree orbax restores into: ``structure``, in the meta of checkpoints written since 2026-12-17)."""
    abstract = trainer.abstract_state
    hashes = dict(layout=_layout(abstract), structure=_structure(abstract))
    differ = [name for name, mine in hashes.items() if name in meta and meta[name] != mine]
    if not differ:
        return None
    asked = _describe(trainer.cfg, trainer)
    if meta["holds"] != asked:
        return f"resume: checkpoint {path} holds {meta['holds']}, but this run asks for {asked}"
    name = differ[0]
    return (f"resume: checkpoint {path} holds {asked} as asked, but in the state layout of another apaa_jax "
            f"version ({name} hash {meta[name][:12]}, this version's {hashes[name][:12]}); "
            f"load it with the version that wrote it, or train anew")


# --------------------------------------------------------------------------- array fingerprints


def _layout(tree: Any) -> str:
    """A hash of every leaf's path, shape and dtype."""
    lines = [f"{jax.tree_util.keystr(path)} {tuple(x.shape)} {x.dtype}"
             for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def _structure(tree: Any) -> str:
    """A hash of the paths of the tree orbax saves (``_savable``), its empty entries (None) included."""
    paths = jax.tree_util.tree_flatten_with_path(_savable(tree), is_leaf=lambda x: x is None)[0]
    return hashlib.sha256("\n".join(jax.tree_util.keystr(path) for path, _ in paths).encode()).hexdigest()


def _words(x: jax.Array) -> jax.Array:
    """The bits of ``x`` as a flat uint32 vector."""
    if x.dtype == jnp.bool_:
        return x.astype(jnp.uint32).ravel()
    unsigned = {1: jnp.uint8, 2: jnp.uint16, 4: jnp.uint32, 8: jnp.uint32}[x.dtype.itemsize]
    return jax.lax.bitcast_convert_type(x, unsigned).astype(jnp.uint32).ravel()


@jax.jit
def _sums(leaves: list[jax.Array]) -> jax.Array:
    """Per leaf, the wrapping sums of its words and of its words times odd position weights."""
    def one(x):
        u = _words(x)
        weight = jnp.arange(u.size, dtype=jnp.uint32) * jnp.uint32(0x9E3779B1) | jnp.uint32(1)
        return jnp.stack([jnp.sum(u, dtype=jnp.uint32), jnp.sum(u * weight, dtype=jnp.uint32)])
    return jnp.stack([one(x) for x in leaves]) if leaves else jnp.zeros((0, 2), jnp.uint32)


def _checksum(tree: Any) -> str:
    """A checksum of every bit of every leaf, computed on the device (no host copy of the buffers)."""
    return hashlib.sha256(host_value(_sums(jax.tree.leaves(tree))).tobytes()).hexdigest()


# --------------------------------------------------------------------------- the manager


def _savable(tree: Any) -> Any:
    """``tree`` with its zero-size arrays as None: orbax refuses to save them, and MJX states
    hold some (e.g. the actuator activations of a model that has none)."""
    return jax.tree.map(lambda x: None if np.prod(x.shape) == 0 else x, tree)


def _refill(restored: Any, abstract: Any) -> Any:
    """Undo ``_savable``: the zero-size arrays back from the target's shapes, dtypes and shardings."""
    def fill(r, a):
        if a is not None and np.prod(a.shape) == 0:
            return jax.device_put(np.zeros(a.shape, a.dtype), a.sharding)
        return r
    return jax.tree.map(fill, restored, abstract, is_leaf=lambda x: x is None)


class Checkpoints:
    """The orbax ``CheckpointManager`` of ``RUN_DIR/checkpoints``: synchronous saves, newest ``keep`` kept.

    ``write=False`` opens an existing directory for reading without changing anything in it;
    ``write=True`` creates it and removes the temporary directories of interrupted saves.
    """

    def __init__(self, run_dir: Path | str, keep: int = 2, *, write: bool = True):
        self.run_dir = Path(run_dir)
        self.directory = (self.run_dir / CHECKPOINT_DIR).absolute()
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep if write else None, create=write, cleanup_tmp_directories=write,
            enable_async_checkpointing=False)
        self.manager = ocp.CheckpointManager(self.directory, options=options)

    def steps(self) -> list[int]:
        """Env steps of the finalized checkpoints, oldest first."""
        return sorted(self.manager.all_steps())

    def close(self) -> None:
        self.manager.close()

    def save(self, trainer: Trainer, state: TrainerState, *, epoch: int, rows: int) -> int:
        """Save ``state`` after epoch index ``epoch`` with ``rows`` metrics rows written; returns its step."""
        cfg = trainer.cfg
        step = (epoch + 1) * cfg.steps_per_epoch
        core = state.replace(buffer=None)
        items = dict(state=ocp.args.StandardSave(_savable(core)))
        digest = dict(state=_checksum(core))
        if cfg.checkpoint_buffer:
            items["buffer"] = ocp.args.StandardSave(_savable(state.buffer))
            digest["buffer"] = _checksum(state.buffer)
        meta = dict(format=FORMAT, epoch=epoch, rows=rows, env_steps=step, buffer=cfg.checkpoint_buffer,
                    holds=_describe(cfg, trainer), layout=_layout(state), structure=_structure(state),
                    checksum=digest,
                    config=config_to_dict(cfg), saved_at=time.strftime("%Y-%m-%d %H:%M:%S"))
        try:
            saved = self.manager.save(step, args=ocp.args.Composite(meta=ocp.args.JsonSave(meta), **items))
        except Exception as err:  # a full or read-only disk: one line, and the older checkpoints stay
            code = disk_error(err)
            if code is None:
                raise
            raise DiskError(self.directory / str(step), code, "saving checkpoint") from err
        if not saved:
            raise RuntimeError(f"orbax declined to save checkpoint {step} in {self.directory}")
        return step

    def read_meta(self, step: int) -> dict[str, Any]:
        """The JSON item of checkpoint ``step``; CorruptCheckpoint if it cannot be read."""
        try:
            meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
        except Exception as err:  # orbax and tensorstore raise many kinds
            raise CorruptCheckpoint(f"its meta item is unreadable ({short(err)})") from None
        required = ("format", "epoch", "rows", "env_steps", "buffer", "holds", "layout", "checksum", "config")
        if (not isinstance(meta, dict) or any(k not in meta for k in required) or meta["env_steps"] != step
                or not isinstance(meta["checksum"], dict)):
            raise CorruptCheckpoint("its meta item is incomplete")
        return meta

    def restore(self, step: int, trainer: Trainer, *, buffer: bool = True) -> tuple[TrainerState, dict[str, Any]]:
        """Checkpoint ``step`` as a ``TrainerState`` for ``trainer``'s config, and its meta item.

        The state's ``buffer`` is None unless ``buffer`` is set and the checkpoint holds one.
        Raises ConfigError if it holds another layout (env, algo, network shape, seeds, buffer
        size) and CorruptCheckpoint if it is unreadable or fails its checksum.
        """
        meta = self.read_meta(step)
        abstract = trainer.abstract_state
        mismatch = _layout_mismatch(self.directory / str(step), meta, trainer)
        if mismatch:
            raise ConfigError(mismatch)
        items = dict(state=ocp.args.StandardRestore(_savable(abstract.replace(buffer=None))))
        with_buffer = buffer and meta["buffer"]
        if with_buffer:
            items["buffer"] = ocp.args.StandardRestore(_savable(abstract.buffer))
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as err:
            raise CorruptCheckpoint(f"its arrays are unreadable ({short(err)})") from None
        restored_state = _refill(restored.state, abstract.replace(buffer=None))
        restored_buffer = _refill(restored.buffer, abstract.buffer) if with_buffer else None
        if _checksum(restored_state) != meta["checksum"]["state"] or (
                with_buffer and _checksum(restored_buffer) != meta["checksum"]["buffer"]):
            raise CorruptCheckpoint("its arrays fail their checksum")
        state = restored_state.replace(buffer=restored_buffer)
        return state, meta

    def restore_newest(self, trainer: Trainer, *, buffer: bool = True) -> tuple[TrainerState, dict[str, Any]]:
        """The newest checkpoint that restores; warns on stderr about each newer one that does not."""
        steps = self.steps()
        if not steps:
            raise ConfigError(f"resume: {self.directory} holds no complete checkpoint")
        for step in reversed(steps):
            try:
                return self.restore(step, trainer, buffer=buffer)
            except CorruptCheckpoint as err:
                print(f"warning: checkpoint {self.directory / str(step)} is damaged: {err}; "
                      f"trying an older one", file=sys.stderr)
        raise ConfigError(f"resume: none of the {len(steps)} checkpoints in {self.directory} can be restored")


def has_checkpoint(run_dir: Path | str) -> bool:
    """Whether ``run_dir`` holds a finalized checkpoint to resume from (changes nothing)."""
    if not (Path(run_dir) / CHECKPOINT_DIR).is_dir():
        return False
    reader = Checkpoints(run_dir, write=False)
    try:
        return bool(reader.steps())
    finally:
        reader.close()


def set_aside_after(run_dir: Path | str, step: int) -> None:
    """Move the checkpoints newer than ``step`` (the damaged ones) to ``RUN_DIR/corrupt_checkpoints``."""
    run_dir = Path(run_dir)
    directory = run_dir / CHECKPOINT_DIR
    for path in sorted(directory.iterdir()) if directory.is_dir() else []:
        if path.name.isdigit() and int(path.name) > step:
            target = run_dir / SET_ASIDE_DIR / f"{path.name}-{time.strftime('%Y%m%d-%H%M%S')}"
            target.parent.mkdir(exist_ok=True)
            shutil.move(str(path), str(target))
            print(f"warning: moved the damaged checkpoint {path} to {target}", file=sys.stderr)


# --------------------------------------------------------------------------- resuming


@dataclasses.dataclass
class Resumed:
    """Where a resumed run continues: its directory, the restored state and the checkpoint's meta."""

    run_dir: Path
    state: TrainerState  # ``buffer`` is None when the checkpoint holds none
    meta: dict[str, Any]
    rows: list[dict[str, Any]]  # the metrics rows the checkpoint had seen

    @property
    def step(self) -> int:
        return int(self.meta["env_steps"])


def resume(cfg: TrainConfig, trainer: Trainer) -> Resumed:
    """Check that ``cfg`` may continue ``cfg.resume`` and restore its newest valid checkpoint.

    Reads only (the caller truncates metrics.jsonl to ``rows``). Raises ConfigError naming the
    fields that differ from the run's config.yaml (or from the checkpoint's config) in a way that
    changes the computation, if the checkpoint holds another layout, or if it is already past
    ``total_steps``.
    """
    run_dir = Path(cfg.resume)
    if not run_dir.is_dir():
        raise ConfigError(f"resume: {run_dir} is not a directory")
    if cfg.run_dir and Path(cfg.run_dir).resolve() != run_dir.resolve():
        raise ConfigError(f"run_dir: a resumed run continues in {run_dir}; leave run_dir unset "
                          f"(got {cfg.run_dir})")
    asked = config_to_dict(cfg)
    differ = config_differences(load_run_config(run_dir), asked)
    if differ:
        raise ConfigError(f"resume: the config differs from {run_dir / 'config.yaml'} in fields that change "
                          f"the computation: {'; '.join(differ)}")
    if not (run_dir / CHECKPOINT_DIR).is_dir():
        raise ConfigError(f"resume: {run_dir} holds no checkpoints directory{NO_CHECKPOINT_ADVICE}")
    reader = Checkpoints(run_dir, write=False)
    try:
        if not reader.steps():
            raise ConfigError(f"resume: {reader.directory} holds no complete checkpoint{NO_CHECKPOINT_ADVICE}")
        state, meta = reader.restore_newest(trainer)
    finally:
        reader.close()
    differ = config_differences(meta["config"], asked)
    if differ:
        raise ConfigError(f"resume: checkpoint {meta['env_steps']} was written by a run whose config differs "
                          f"in fields that change the computation: {'; '.join(differ)}")
    if meta["epoch"] + 1 > cfg.num_epochs:
        raise ConfigError(f"total_steps: the newest checkpoint of {run_dir} is at {meta['env_steps']:,} env steps, "
                          f"past total_steps={cfg.total_steps:,}")
    return Resumed(run_dir=run_dir, state=state, meta=meta, rows=read_rows(run_dir, meta["rows"]))


def read_rows(run_dir: Path, rows: int) -> list[dict[str, Any]]:
    """The first ``rows`` rows of ``metrics.jsonl``; ConfigError if it has fewer."""
    path = run_dir / "metrics.jsonl"
    lines = path.read_bytes().split(b"\n") if path.is_file() else []
    kept = lines[:rows]
    if len(kept) < rows or any(not line.strip() for line in kept):
        raise ConfigError(f"resume: {path} has fewer than the {rows} rows the checkpoint has seen")
    try:
        return [json.loads(line) for line in kept]
    except json.JSONDecodeError as err:
        raise ConfigError(f"resume: {path} is damaged within its first {rows} rows ({err})") from None
