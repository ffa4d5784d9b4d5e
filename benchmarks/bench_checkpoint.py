"""Checkpoint cost: save and restore seconds and bytes on disk for a full trainer state.

Default: humanoid, 10 seeds, 1M-transition buffers per seed, filled with random data (so the
bytes are not flattered by compressible zeros). Saves are synchronous (the next epoch
reuses the donated buffers), so a save stalls training for its whole duration: the script
also times one training epoch, to state the stall as a fraction of the training time
between two checkpoints at the default ``checkpoint_every``.

    python benchmarks/bench_checkpoint.py --env humanoid --seeds 10 --buffer 1000000 --out ckpt.json
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from apaa_jax.runs import resume, rundir
from apaa_jax.runs.checkpoint import Checkpoints
from apaa_jax.config import build_config
from apaa_jax.training.trainer import build_trainer
from record import OUT_HELP, out_path, provenance


def _dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def bench(env: str, seeds: int, buffer: int, iterations: int, directory: Path) -> dict:
    cfg = build_config(dict(preset="none", env=env, num_seeds=seeds, buffer_size=buffer, warmup_steps=0, eval_every=iterations))
    trainer = build_trainer(cfg)
    state = trainer.init()
    state, _ = jax.block_until_ready(trainer.run_epoch(state))  # compile
    t0 = time.perf_counter()
    state, _ = jax.block_until_ready(trainer.run_epoch(state))
    epoch_s = time.perf_counter() - t0
    print(json.dumps(dict(epoch_s=epoch_s, iterations=iterations)), flush=True)
    noise = jax.jit(lambda d, k: jax.tree.map(lambda x: jax.random.normal(k, x.shape, x.dtype), d))
    state = state.replace(buffer=state.buffer.replace(
        data=noise(state.buffer.data, jax.random.PRNGKey(0)), size=jnp.full_like(state.buffer.size, buffer)))
    saver = Checkpoints(directory, keep=2)
    t0 = time.perf_counter()
    resume.save(saver, trainer, state, epoch=0, rows=1)
    save_s = time.perf_counter() - t0
    saver.close()
    size = _dir_bytes(rundir.checkpoints_dir(directory))
    print(json.dumps(dict(epoch_s=epoch_s, save_s=save_s, checkpoint_bytes=size)), flush=True)
    t0 = time.perf_counter()
    restored, _ = resume.restore_newest(directory, trainer)
    jax.block_until_ready(restored)
    restore_s = time.perf_counter() - t0
    steps_between = cfg.checkpoint_every
    train_s_between = epoch_s * steps_between / cfg.steps_per_epoch
    return dict(env=env, seeds=seeds, buffer_per_seed=buffer, checkpoint_bytes=size, save_s=save_s,
                restore_s=restore_s, save_gb_per_s=size / save_s / 1e9, epoch_s=epoch_s,
                steps_per_epoch=cfg.steps_per_epoch, checkpoint_every=steps_between,
                stall_fraction_at_default_every=save_s / (save_s + train_s_between))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="humanoid")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--buffer", type=int, default=1_000_000)
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--dir", default="", help="where to write (default: a temporary folder, removed after)")
    parser.add_argument("--out", default="", help=OUT_HELP)
    args = parser.parse_args()
    directory = Path(args.dir or tempfile.mkdtemp(prefix="apaa-ckpt-bench-"))
    try:
        row = bench(args.env, args.seeds, args.buffer, args.iterations, directory)
    finally:
        if not args.dir:
            shutil.rmtree(directory, ignore_errors=True)
    row.update(device=jax.devices()[0].device_kind, jax=jax.__version__)
    print(json.dumps(row))
    out_path(args.out, "bench_checkpoint").write_text(json.dumps(dict(row, **provenance()), indent=1))


if __name__ == "__main__":
    main()
