"""Checkpoints (orbax): save a ``TrainerState`` with a JSON meta item, restore it, verify it.

``RUN_DIR/checkpoints/<env steps per seed>/`` holds three orbax items:

* ``state``: every array of the ``TrainerState`` but the replay buffers: parameters, targets,
  optimiser states, counters, env states, loop keys, ``env_steps``;
* ``buffer``: the replay buffers (left out when ``checkpoint_buffer=false``);
* ``meta``: JSON with the env steps, whether the buffers are saved, signatures of the state's
  layout and tree, a checksum of every saved array, and what the caller adds (``apaa_jax.runs.resume``
  adds the epoch index, the metrics rows written, the config and a description of the layout).

Saves are synchronous. ``run_epoch`` donates the state, so the next epoch overwrites the
buffers in place, and on CPU the host view orbax would write from asynchronously *is* that
device memory. Orbax writes a checkpoint into ``<step>.orbax-checkpoint-tmp`` and renames it
once it is complete, so a save cut off half-way is never listed (a writing ``Checkpoints``
removes such leftovers, whose name a new save of that step would reuse), and it deletes old
checkpoints only after the new one is finalized. The checksum catches files damaged after
that, also single flipped bits that tensorstore reads back silently: ``restore`` raises
``CorruptCheckpoint`` for such a checkpoint.

A restore goes into an abstract state (``trainer.abstract_state``, the traced shapes of ``init``),
so shapes and dtypes are checked and static fields come from the caller's config; ``misfit`` tells
first whether the saved layout is that state's. Which checkpoint to restore, and whether a config
may continue it, is ``apaa_jax.runs.resume``'s. No pickle anywhere: arrays go through orbax, the rest
is JSON.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from apaa_jax.runs import rundir, testhooks
from apaa_jax.core.errors import CorruptCheckpoint, DiskError
from apaa_jax.runs.faults import disk_error, short
from apaa_jax.training.sharding import host_value
from apaa_jax.training.trainer import TrainerState

__all__ = ["Checkpoints", "CorruptCheckpoint", "FORMAT", "has_checkpoint", "misfit", "layout", "structure", "checksum"]

FORMAT = 1
# The meta keys every checkpoint holds (the caller's own come on top).
META_KEYS = ("format", "env_steps", "buffer", "layout", "checksum")


class _EchoesOf(logging.Filter):
    """Drops a log record that repeats an error of a save into ``directory``: orbax logs the exception of each of
    its writer threads (absl, a traceback each; a thread the failed save abandoned fails again at the
    interpreter's exit), and asyncio that of each write task under ``directory`` it abandoned."""

    WRITER_THREAD = "_SignalingThread.run() raised an exception"

    def __init__(self, directory: Path):
        super().__init__()
        self.directory = str(directory)

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage() + (repr(record.exc_info[1]) if record.exc_info else "")
        return self.WRITER_THREAD not in text and self.directory not in text


def _quiet_closed_loop(hook):
    """``sys.unraisablehook`` without TensorStore's callbacks into the event loop of a save that failed, which
    orbax has closed by then (RuntimeError('Event loop is closed'), one traceback per pending write)."""
    def quiet(unraisable):
        error = unraisable.exc_value
        if not (isinstance(error, RuntimeError) and str(error) == "Event loop is closed"):
            hook(unraisable)
    return quiet


@contextlib.contextmanager
def _errors_reported_once(directory: Path):
    """Within, a save whose writes fail reports the failure once, as its exception (which ``Checkpoints.save``
    turns into one line for a disk fault), without orbax's and TensorStore's echoes of it (``_EchoesOf``,
    ``_quiet_closed_loop``). After a failed save they stay quiet: its abandoned writes report after it returns."""
    echoes, loggers, hook = _EchoesOf(directory), [logging.getLogger("absl"), logging.getLogger("asyncio")], \
        sys.unraisablehook
    for log in loggers:
        log.addFilter(echoes)
    sys.unraisablehook = _quiet_closed_loop(hook)
    yield
    for log in loggers:  # not reached when the save raised
        log.removeFilter(echoes)
    sys.unraisablehook = hook


# --------------------------------------------------------------------------- array fingerprints


def layout(tree: Any) -> str:
    """A hash of every leaf's path, shape and dtype."""
    lines = [f"{jax.tree_util.keystr(path)} {tuple(x.shape)} {x.dtype}"
             for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def structure(tree: Any) -> str:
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


def checksum(tree: Any) -> str:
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


def misfit(meta: Mapping[str, Any], abstract: TrainerState) -> str | None:
    """The first signature of ``meta`` that ``abstract`` does not share (``layout``: a leaf added or
    reshaped; ``structure``: an empty field added or dropped, which holds no leaf but changes the
    tree orbax restores into; optional in format 1, so a meta without it is checked by its layout alone), or None."""
    for name, mine in (("layout", layout(abstract)), ("structure", structure(abstract))):
        if name in meta and meta[name] != mine:
            return name
    return None


class Checkpoints:
    """The orbax ``CheckpointManager`` of ``RUN_DIR/checkpoints``: synchronous saves, newest ``keep`` kept.

    ``write=False`` opens an existing directory for reading without changing anything in it;
    ``write=True`` creates it and removes the temporary directories of interrupted saves.
    """

    def __init__(self, run_dir: Path | str, keep: int = 2, *, write: bool = True):
        self.run_dir = Path(run_dir)
        self.directory = rundir.checkpoints_dir(self.run_dir).absolute()
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep if write else None, create=write, cleanup_tmp_directories=write,
            enable_async_checkpointing=False)
        self.manager = ocp.CheckpointManager(self.directory, options=options)

    def steps(self) -> list[int]:
        """Env steps of the finalized checkpoints, oldest first."""
        return sorted(self.manager.all_steps())

    def close(self) -> None:
        self.manager.close()

    def save(self, state: TrainerState, *, step: int, buffer: bool, meta: Mapping[str, Any]) -> int:
        """Save ``state`` as checkpoint ``step`` (its buffers too if ``buffer``), ``meta`` added to its
        meta item; returns ``step``. DiskError if the disk refuses it (the older checkpoints stay)."""
        core = state.replace(buffer=None)
        items = dict(state=ocp.args.StandardSave(_savable(core)))
        digest = dict(state=checksum(core))
        if buffer:
            items["buffer"] = ocp.args.StandardSave(_savable(state.buffer))
            digest["buffer"] = checksum(state.buffer)
        meta = dict(format=FORMAT, **meta, env_steps=step, buffer=buffer, layout=layout(state),
                    structure=structure(state), checksum=digest, saved_at=time.strftime("%Y-%m-%d %H:%M:%S"))
        items.update(testhooks.save_items(step))  # none unless a test asks to stop inside this save
        try:
            with _errors_reported_once(self.directory):
                saved = self.manager.save(step, args=ocp.args.Composite(meta=ocp.args.JsonSave(meta), **items))
        except Exception as err:  # a full or read-only disk: one line, and the older checkpoints stay
            code = disk_error(err)
            if code is None:
                raise
            raise DiskError(self.directory / str(step), code, "saving checkpoint") from err
        if not saved:
            raise RuntimeError(f"orbax declined to save checkpoint {step} in {self.directory}")
        return step

    def read_meta(self, step: int, required: Iterable[str] = ()) -> dict[str, Any]:
        """The JSON item of checkpoint ``step``; CorruptCheckpoint if it cannot be read or lacks a key
        of its own or of ``required`` (the caller's)."""
        try:
            meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
        except Exception as err:  # orbax and tensorstore raise many kinds
            raise CorruptCheckpoint(f"its meta item is unreadable ({short(err)})") from None
        if (not isinstance(meta, dict) or any(k not in meta for k in (*META_KEYS, *required))
                or meta["env_steps"] != step or not isinstance(meta["checksum"], dict)):
            raise CorruptCheckpoint("its meta item is incomplete")
        return meta

    def restore(self, step: int, abstract: TrainerState, meta: Mapping[str, Any], *,
                buffer: bool = True) -> TrainerState:
        """Checkpoint ``step`` (its meta item ``meta``, ``read_meta``) as a state of ``abstract``'s shapes.

        The state's ``buffer`` is None unless ``buffer`` is set and the checkpoint holds one.
        CorruptCheckpoint if its arrays are unreadable or fail their checksum. Check ``misfit`` first:
        a state of another layout reads as unreadable arrays here.
        """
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
        if checksum(restored_state) != meta["checksum"]["state"] or (
                with_buffer and checksum(restored_buffer) != meta["checksum"]["buffer"]):
            raise CorruptCheckpoint("its arrays fail their checksum")
        return restored_state.replace(buffer=restored_buffer)


def has_checkpoint(run_dir: Path | str) -> bool:
    """Whether ``run_dir`` holds a finalized checkpoint (changes nothing)."""
    if not rundir.checkpoints_dir(run_dir).is_dir():
        return False
    reader = Checkpoints(run_dir, write=False)
    try:
        return bool(reader.steps())
    finally:
        reader.close()
