"""Resuming a run: which checkpoint it continues from, which configs may continue it, and what a
resumed run rewrites of its directory.

The rules, in the order ``resume`` applies them (each refusal a ``ConfigError`` of one line, given
before anything is written):

1. the asked config may differ from the run's ``config.yaml``, and from the checkpoint's own config,
   only in ``COSMETIC_FIELDS`` (``config_differences``; ``check_same_config`` for a directory a
   grid or a comparison would continue);
2. the newest checkpoint that restores is taken: a damaged one (unreadable, or failing its
   checksum) is skipped with a warning and set aside once the run goes on (``continue_in``);
3. a checkpoint whose saved layout is not the state this version builds for the asked config is
   refused with the layout it holds and what to do (``layout_mismatch``): a checkpoint of another
   apaa_jax version resumes if its state's layout is this one's, whatever version wrote it;
4. a checkpoint past ``total_steps`` is refused;
5. ``metrics.jsonl`` is cut back to the rows the checkpoint had seen, so the resumed run appends
   exactly the rows the uninterrupted one would have.

A module of its own, neither ``rundir`` nor ``checkpoint``: these rules need the config and the
trainer (the abstract state a checkpoint must fit), while ``apaa_jax.runs.rundir`` is plain file I/O
that the analysis modules import without the trainer and ``apaa_jax.runs.checkpoint`` is orbax I/O
that knows neither configs nor trainers.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

from apaa_jax.runs import checkpoint, rundir
from apaa_jax.runs.checkpoint import Checkpoints
from apaa_jax.agents.agent_config import flatten_dotted
from apaa_jax.config import TrainConfig, config_from_dict, config_to_dict
from apaa_jax.config.coerce import _check_path
from apaa_jax.runs.distributed import barrier, is_primary
from apaa_jax.core.errors import ConfigError, CorruptCheckpoint
from apaa_jax.training.trainer import Trainer, TrainerState

__all__ = ["COSMETIC_FIELDS", "Resumed", "resume", "resume_config", "config_differences", "check_same_config",
           "layout_mismatch", "checkpoint_due", "save", "restore", "restore_newest", "continue_in", "runs_in_dirs"]

# Fields a resumed run may change: they do not change what an epoch computes.
COSMETIC_FIELDS = frozenset({"run_dir", "overwrite", "tensorboard", "resume", "checkpoint_every",
                             "keep_checkpoints", "checkpoint_buffer", "total_steps", "devices"})
# The meta keys ``save`` adds to a checkpoint, which a resume reads back.
META_KEYS = ("epoch", "rows", "holds", "config")
# A run stopped before its first checkpoint has nothing to continue from.
NO_CHECKPOINT_ADVICE = (" (the run stopped before its first checkpoint); start it again with the same "
                        "settings and overwrite=true")


# --------------------------------------------------------------------------- configs


def resume_config(overrides: Mapping[str, Any]) -> TrainConfig:
    """The config of ``overrides["resume"]``'s config.yaml with ``overrides`` (dotted keys) on top.

    The saved ``run_dir`` is dropped: the run continues where it is now, also if it was moved.
    """
    _check_path("resume", str(overrides["resume"]))  # before the filesystem is asked: ENAMETOOLONG
    saved = flatten_dotted(rundir.read_config(overrides["resume"]))
    return config_from_dict({**saved, "run_dir": ""}, flatten_dotted(overrides))


def config_differences(saved: Mapping[str, Any], asked: Mapping[str, Any]) -> list[str]:
    """``key (saved X, asked Y)`` for every field outside ``COSMETIC_FIELDS`` whose values differ. ``asked`` is
    nested as ``config_to_dict`` writes it (sequences as lists, as config.yaml and a results cell hold them)."""
    saved = flatten_dotted(config_to_dict(config_from_dict(saved)))  # defaults filled in, types normalised
    asked = flatten_dotted(asked)
    return [f"{key} (saved {saved[key]!r}, asked {asked.get(key)!r})" for key in saved
            if key not in COSMETIC_FIELDS and saved[key] != asked.get(key)]


def check_same_config(run_dir: Path | str, cfg: TrainConfig, name: str) -> None:
    """ConfigError naming ``name`` if ``run_dir`` was run with a config that computes otherwise than ``cfg``."""
    differ = config_differences(rundir.read_config(run_dir), config_to_dict(cfg))
    if differ:
        raise ConfigError(f"{name}: {run_dir} was run with another config ({'; '.join(differ)}); "
                          f"use another --name or the same settings")


# --------------------------------------------------------------------------- checkpoints of a run


def _describe(cfg: TrainConfig, trainer: Trainer) -> str:
    return (f"env={cfg.env} algo={cfg.algo} (obs {trainer.obs_size}, action {trainer.env.action_size}), "
            f"hidden_sizes={','.join(map(str, cfg.agent.hidden_sizes))}, num_seeds={cfg.num_seeds}, "
            f"num_envs={cfg.num_envs}, buffer_size={cfg.buffer_size}")


def layout_mismatch(path: Path, meta: Mapping[str, Any], trainer: Trainer) -> str | None:
    """Why checkpoint ``path`` cannot restore into ``trainer``, or None if it can: the config it was
    written for, or, where that reads the same, the state layout of another apaa_jax version."""
    name = checkpoint.misfit(meta, trainer.abstract_state)
    if name is None:
        return None
    asked = _describe(trainer.cfg, trainer)
    if meta["holds"] != asked:
        return f"resume: checkpoint {path} holds {meta['holds']}, but this run asks for {asked}"
    mine = getattr(checkpoint, name)(trainer.abstract_state)  # checkpoint.layout or checkpoint.structure
    return (f"resume: checkpoint {path} holds {asked} as asked, but in the state layout of another apaa_jax "
            f"version ({name} hash {meta[name][:12]}, this version's {mine[:12]}); "
            f"load it with the version that wrote it, or train anew")


def checkpoint_due(cfg: TrainConfig, epoch: int, stopping: bool) -> bool:
    """Is a checkpoint saved after epoch index ``epoch``? Every ``checkpoint_every`` env steps rounded up
    to whole epochs (0: none but the last), at the last epoch, and when the run is ``stopping``."""
    period = math.ceil(cfg.checkpoint_every / cfg.steps_per_epoch) if cfg.checkpoint_every else cfg.num_epochs
    return (epoch + 1) % period == 0 or epoch + 1 == cfg.num_epochs or stopping


def save(saver: Checkpoints, trainer: Trainer, state: TrainerState, *, epoch: int, rows: int) -> int:
    """Save ``state`` after epoch index ``epoch`` with ``rows`` metrics rows written; returns its step
    (the env steps per seed at the epoch's end). The meta item holds what a resume reads back."""
    cfg = trainer.cfg
    return saver.save(state, step=(epoch + 1) * cfg.steps_per_epoch, buffer=cfg.checkpoint_buffer,
                      meta=dict(epoch=epoch, rows=rows, holds=_describe(cfg, trainer), config=config_to_dict(cfg)))


def restore(reader: Checkpoints, step: int, trainer: Trainer, *, buffer: bool = True
            ) -> tuple[TrainerState, dict[str, Any]]:
    """Checkpoint ``step`` as a ``TrainerState`` for ``trainer``'s config, and its meta item.

    The state's ``buffer`` is None unless ``buffer`` is set and the checkpoint holds one.
    Raises ConfigError if it holds another layout (env, algo, network shape, seeds, buffer
    size, or another version's state) and CorruptCheckpoint if it is unreadable or fails its checksum.
    """
    meta = reader.read_meta(step, META_KEYS)
    mismatch = layout_mismatch(reader.directory / str(step), meta, trainer)
    if mismatch:
        raise ConfigError(mismatch)
    return reader.restore(step, trainer.abstract_state, meta, buffer=buffer), meta


def restore_newest(run_dir: Path | str, trainer: Trainer, *, buffer: bool = True, advice: str = ""
                   ) -> tuple[TrainerState, dict[str, Any]]:
    """The newest checkpoint of ``run_dir`` that restores; warns on stderr about each newer one that
    does not. Changes nothing in the directory. ``advice`` ends the refusal of a directory with none."""
    reader = Checkpoints(run_dir, write=False)
    try:
        steps = reader.steps()
        if not steps:
            raise ConfigError(f"resume: {reader.directory} holds no complete checkpoint{advice}")
        for step in reversed(steps):
            try:
                return restore(reader, step, trainer, buffer=buffer)
            except CorruptCheckpoint as err:
                print(f"warning: checkpoint {reader.directory / str(step)} is damaged: {err}; "
                      f"trying an older one", file=sys.stderr)
        raise ConfigError(f"resume: none of the {len(steps)} checkpoints in {reader.directory} can be restored")
    finally:
        reader.close()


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

    @property
    def first_epoch(self) -> int:
        return int(self.meta["epoch"]) + 1


def resume(cfg: TrainConfig, trainer: Trainer) -> Resumed:
    """Check that ``cfg`` may continue ``cfg.resume`` and restore its newest valid checkpoint.

    Reads only (``continue_in`` writes). Raises ConfigError naming the fields that differ from the
    run's config.yaml (or from the checkpoint's config) in a way that changes the computation, if
    the checkpoint holds another layout, or if it is already past ``total_steps``.
    """
    run_dir = Path(cfg.resume)
    if not run_dir.is_dir():
        raise ConfigError(f"resume: {run_dir} is not a directory")
    if cfg.run_dir and Path(cfg.run_dir).resolve() != run_dir.resolve():
        raise ConfigError(f"run_dir: a resumed run continues in {run_dir}; leave run_dir unset "
                          f"(got {cfg.run_dir})")
    asked = config_to_dict(cfg)
    differ = config_differences(rundir.read_config(run_dir), asked)
    if differ:
        raise ConfigError(f"resume: the config differs from {run_dir / rundir.CONFIG_NAME} in fields that change "
                          f"the computation: {'; '.join(differ)}")
    if not rundir.checkpoints_dir(run_dir).is_dir():
        raise ConfigError(f"resume: {run_dir} holds no {rundir.CHECKPOINT_DIR} directory{NO_CHECKPOINT_ADVICE}")
    state, meta = restore_newest(run_dir, trainer, advice=NO_CHECKPOINT_ADVICE)
    differ = config_differences(meta["config"], asked)
    if differ:
        raise ConfigError(f"resume: checkpoint {meta['env_steps']} was written by a run whose config differs "
                          f"in fields that change the computation: {'; '.join(differ)}")
    if meta["epoch"] + 1 > cfg.num_epochs:
        raise ConfigError(f"total_steps: the newest checkpoint of {run_dir} is at {meta['env_steps']:,} env steps, "
                          f"past total_steps={cfg.total_steps:,}")
    return Resumed(run_dir=run_dir, state=state, meta=meta, rows=rundir.read_rows(run_dir, meta["rows"]))


def continue_in(resumed: Resumed, cfg: TrainConfig) -> None:
    """Make ``resumed``'s directory the run ``cfg`` continues: ``metrics.jsonl`` cut back to the rows
    its checkpoint had seen, ``config.yaml`` rewritten (a cosmetic field may have changed) and the
    damaged checkpoints newer than it set aside. On every process after ``resume``: process 0 says
    where the run goes on from and writes while the others wait."""
    if is_primary():
        print(f"resuming from the checkpoint at {resumed.step:,} env steps per seed: "
              f"{rundir.checkpoints_dir(resumed.run_dir) / str(resumed.step)}", file=sys.stderr, flush=True)
    barrier("apaa_jax:resume_checked")
    if is_primary():
        rundir.truncate_metrics(resumed.run_dir, len(resumed.rows))
        rundir.write_config(resumed.run_dir, cfg)
        rundir.set_aside_after(resumed.run_dir, resumed.step)
    barrier("apaa_jax:resume_ready")


def runs_in_dirs(cfgs: Sequence[TrainConfig], run_dirs: Sequence[Path | str], *, resume: bool
                 ) -> tuple[list[TrainConfig], list[Path | str | None]]:
    """The configs and run directories to give ``train`` / ``train_cohort`` for runs that live in
    ``run_dirs``: each continues from its directory's checkpoint (``resume``; the directory comes
    from the checkpoint, so None) or starts afresh there, replacing what it holds."""
    if resume:
        return [dataclasses.replace(c, resume=str(d)) for c, d in zip(cfgs, run_dirs)], [None] * len(cfgs)
    return [dataclasses.replace(c, overwrite=True) for c in cfgs], list(run_dirs)
