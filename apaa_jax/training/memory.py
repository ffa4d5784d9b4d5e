"""What a run holds in device memory, estimated before anything is allocated, and the check that
refuses a run too large for its devices (docs/reliability.md).

``run_memory`` counts every carried array exactly, from ``jax.eval_shape`` of the trainer's
``init`` (``Trainer.abstract_state``: agents, replay buffers, env states, loop keys, the reservoir),
and adds what the programs hold while they run, which is not carried and which XLA would say only
after compiling them: working copies of the env states, rollout records, and the networks'
activations. Those additions are counts of what the programs build, with the constants below;
none was measured against XLA's own figure (BENCHMARKS.md records device memory peaks of whole
runs, e.g. "Seeds on one GPU", not these parts). A run near the limit can pass the check and
still run out of memory.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np

from apaa_jax.core import replay
from apaa_jax.core.errors import ConfigError
from apaa_jax.training.trainer import Trainer, rollout_policies
from apaa_jax.training.value_bias import discount_horizon

__all__ = ["run_memory", "check_run_memory", "device_memory_bytes", "USABLE_FRACTION"]

# Bytes of one value of the programs' float32 (and bool, counted as wide) arrays.
FLOAT_BYTES = 4
# Copies of the env states an epoch holds at once: the carried one, the step's new one and what it
# is built from (its observations, transitions and contacts); likewise for an evaluation's rollout.
ENV_COPIES = 3
# Activations a network keeps per hidden unit for the backward pass: before and after the nonlinearity.
ACTIVATIONS_PER_UNIT = 2
# Networks' worth of activations a gradient iteration holds for its batch: the actor, the critics and
# their targets forward and backward, counted twice (a round count that covers every learner, not measured).
LEARNER_NETWORKS = 12
# Networks an evaluation or a buffer-state rollout runs on every state: the policy and the critic (Q).
ROLLOUT_NETWORKS = 2
# Per-step records of an evaluation rollout (``trainer.evaluate_fn``): reward, q, alive, terminal, bonus.
EVAL_RECORDS = 5
# Per-step arrays of a buffer-state rollout (``trainer.buffer_rollout_fn``): its records reward,
# terminal, alive and bonus, and the two returns-to-go computed from them (``value_bias.returns_to_go``).
BUFFER_BIAS_RECORDS = 6
# The share of a device's memory a run may plan to fill (the rest for XLA's own buffers and the
# estimate's error); ``check_run_memory``'s default.
USABLE_FRACTION = 0.8

_PART_NAMES = {"buffer_size": "replay buffers", "num_envs": "env states and acting", "agent.hidden_sizes": "agents",
               "batch_size": "learner", "eval_episodes": "evaluation", "buffer_bias_states": "buffer-state bias"}


def device_memory_bytes() -> int | None:
    """Bytes of memory of the first local device (its ``bytes_limit``; a CPU: the host's physical
    memory), or None where neither is known."""
    stats = jax.local_devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"])
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        return None


def _nbytes(tree: Any) -> int:
    """Bytes of the arrays (or their shapes) of ``tree``."""
    return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree))


def run_memory(trainer: Trainer) -> dict[str, int]:
    """Bytes per device of what a run of ``trainer`` holds, by the config key that sizes each part:
    every carried array (``abstract_state``: nothing is allocated), the epoch's working copies of the
    env states (``ENV_COPIES``), evaluation's env states and rollout records, the activations of the
    networks that act, learn and evaluate, and with ``buffer_bias`` the reservoir and its rollouts."""
    cfg, state, devices = trainer.cfg, trainer.abstract_state, trainer.num_devices
    n = cfg.eval_episodes
    eval_env = jax.eval_shape(lambda k: trainer.env.reset(jax.vmap(lambda x: jax.random.split(x, n))(k), pool=False),
                              trainer.abstract_eval_keys)
    records = trainer.env.episode_length * cfg.num_seeds * n * EVAL_RECORDS * FLOAT_BYTES
    row = ACTIVATIONS_PER_UNIT * FLOAT_BYTES * sum(cfg.agent.hidden_sizes)  # one network, one row of its input
    parts = {
        "buffer_size": _nbytes(state.buffer),
        # acting runs the policy over every env at once
        "num_envs": _nbytes(state.env) * ENV_COPIES + _nbytes(state.key) + cfg.num_seeds * cfg.num_envs * row,
        "agent.hidden_sizes": _nbytes(state.agent),
        "batch_size": cfg.num_seeds * cfg.batch_size * row * LEARNER_NETWORKS,
        "eval_episodes": _nbytes(eval_env) * ENV_COPIES + records + ROLLOUT_NETWORKS * cfg.num_seeds * n * row,
    }
    if cfg.buffer_bias:  # the reservoir, and its rollouts' env states and records (``buffer_rollout_fn``)
        starts = cfg.num_seeds * cfg.buffer_bias_states * len(rollout_policies(trainer.agent))
        env_bytes = _nbytes(state.env) // (cfg.num_seeds * cfg.num_envs)
        steps = discount_horizon(cfg.agent.discount)
        parts["buffer_bias_states"] = (_nbytes(state.reservoir) + starts * env_bytes * ENV_COPIES
                                       + steps * starts * BUFFER_BIAS_RECORDS * FLOAT_BYTES
                                       + ROLLOUT_NETWORKS * starts * row)
    return {key: -(-need // devices) for key, need in parts.items()}


def check_run_memory(trainer: Trainer, fraction: float = USABLE_FRACTION) -> int:
    """Bytes per device the run needs (``run_memory``); ConfigError naming the key of the largest
    part and the largest value of it that fits, if they exceed ``fraction`` of one device."""
    parts = run_memory(trainer)
    need, have = sum(parts.values()), device_memory_bytes()
    if have is None or need <= fraction * have:
        return need
    key = max(parts, key=parts.get)
    cfg = trainer.cfg
    if key == "buffer_size":  # the usual case: its own knobs, seeds and transitions, named
        seeds = -(-cfg.num_seeds // trainer.num_devices)
        size = replay.transition_bytes(trainer.obs_size, trainer.env.action_size)
        raise ConfigError(
            f"buffer_size: replay buffers need {parts[key] / 2**30:.1f} GiB per device ({seeds} seeds x "
            f"{cfg.buffer_size:,} transitions x {size} B; the run {need / 2**30:.1f} GiB in all) but a device has "
            f"{have / 2**30:.1f} GiB; lower buffer_size or num_seeds, or spread the seeds over more devices "
            f"(num_envs={cfg.num_envs} fills them faster)")
    value = cfg.agent.hidden_sizes if key == "agent.hidden_sizes" else getattr(cfg, key)
    room = fraction * have - (need - parts[key])
    allowed = (f"at most about {int(value * room / parts[key]):,}" if room > 0 and not isinstance(value, tuple)
               else "smaller")
    listed = ", ".join(f"{_PART_NAMES[k]} {v / 2**30:.1f}" for k, v in parts.items())
    raise ConfigError(f"{key}: the run needs {need / 2**30:.1f} GiB per device ({listed} GiB) but a device has "
                      f"{have / 2**30:.1f} GiB; {key}={value if not isinstance(value, tuple) else ','.join(map(str, value))} "
                      f"is too large: allowed {allowed} with the other settings")
