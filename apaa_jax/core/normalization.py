"""Observation normalisation: running per-seed mean and variance of every observation collected.

With ``agent.normalize_observations=true`` the learner sees ``(obs − mean) / sqrt(var + ε)``
everywhere (acting, the update's batches, evaluation, saved policies) while the replay buffer
keeps raw observations, so a batch is normalised with the statistics of the moment it is
used — as Brax's SAC and PPO do (``normalize_observations``). The statistics live in the
agent state (``AgentState.obs_stats``) and are checkpointed with it. Off, every function here
is the identity and the statistics stay at their initial values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["RunningStats", "init_stats", "update_stats", "normalize"]

EPSILON = 1e-6


@struct.dataclass
class RunningStats:
    """Count, mean and the sum of squared deviations (M2) per observation dimension."""

    count: jax.Array  # float32 scalar
    mean: jax.Array  # [obs_size]
    m2: jax.Array  # [obs_size]


def init_stats(obs_size: int) -> RunningStats:
    return RunningStats(count=jnp.zeros((), jnp.float32), mean=jnp.zeros((obs_size,), jnp.float32),
                        m2=jnp.zeros((obs_size,), jnp.float32))


def update_stats(stats: RunningStats, obs: jax.Array) -> RunningStats:
    """Merge a batch ``obs`` [N, obs_size] (Chan et al.'s parallel form of Welford's update)."""
    n = jnp.float32(obs.shape[0])
    batch_mean = jnp.mean(obs, axis=0)
    batch_m2 = jnp.sum(jnp.square(obs - batch_mean), axis=0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * (n / total)
    m2 = stats.m2 + batch_m2 + jnp.square(delta) * (stats.count * n / total)
    return RunningStats(count=total, mean=mean, m2=m2)


def normalize(stats: RunningStats, obs: jax.Array) -> jax.Array:
    """``(obs − mean) / sqrt(var + ε)`` with the population variance; identity before any data."""
    var = stats.m2 / jnp.maximum(stats.count, 1.0)
    scaled = (obs - stats.mean) / jnp.sqrt(var + EPSILON)
    return jnp.where(stats.count > 0, scaled, obs)
