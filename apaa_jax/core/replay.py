"""An on-device ring buffer of transitions, one per seed (vmap it over the seed axis).

Insertion writes at a moving index (modulo the capacity): no roll or copy of the whole
array, so a full buffer costs the same to write as an empty one. Sampling is uniform
over the transitions stored so far: one-step transitions (``sample``, the paper's), or
n-step returns read along each env's run of consecutive slots (``sample_n_step``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from apaa_jax.core.types import Transition

__all__ = ["ReplayBuffer", "init_buffer", "add", "sample", "sample_n_step", "transition_bytes", "buffer_bytes"]


@struct.dataclass
class ReplayBuffer:
    """``data`` leaves have a leading capacity axis; ``insert_index`` is the next slot to write."""

    data: Transition
    insert_index: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[-1]


def _example(obs_size: int, action_size: int) -> Transition:
    obs = jnp.zeros((obs_size,), jnp.float32)
    scalar = jnp.zeros((), jnp.float32)
    return Transition(obs=obs, action=jnp.zeros((action_size,), jnp.float32), reward=scalar,
                      next_obs=obs, terminal=scalar, truncated=scalar)


def transition_bytes(obs_size: int, action_size: int) -> int:
    """Bytes of one stored transition (float32 leaves)."""
    return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(_example(obs_size, action_size)))


def buffer_bytes(capacity: int, obs_size: int, action_size: int) -> int:
    return capacity * transition_bytes(obs_size, action_size)


def init_buffer(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), _example(obs_size, action_size))
    return ReplayBuffer(data=data, insert_index=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write a batch of transitions (leading axis N ≤ capacity) at the ring's insert index."""
    n = batch.reward.shape[0]
    capacity = buffer.capacity
    if n > capacity:
        raise ValueError(f"cannot add {n} transitions to a buffer of capacity {capacity}")
    slots = (buffer.insert_index + jnp.arange(n, dtype=jnp.int32)) % capacity

    data = jax.tree.map(lambda store, x: store.at[slots].set(x.astype(store.dtype)), buffer.data, batch)
    return ReplayBuffer(
        data=data,
        insert_index=(buffer.insert_index + n) % capacity,
        size=jnp.minimum(buffer.size + n, capacity),
    )


def _draw_slots(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> jax.Array:
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly, with replacement, from those stored."""
    idx = _draw_slots(buffer, key, batch_size)
    return jax.tree.map(lambda store: store[idx], buffer.data)


def sample_n_step(buffer: ReplayBuffer, key: jax.Array, batch_size: int, n_step: int, stride: int,
                  discount: float) -> Transition:
    """``batch_size`` n-step transitions: starts drawn as ``sample`` draws them, each widened to
    the next ``n_step`` steps of its env (an option; the paper's target is one-step).

    The buffer must have been filled ``stride`` transitions at a time, one per env (the
    trainer's vectorised step of ``num_envs`` envs), so that the env of slot i stepped next
    into slot i + stride (modulo the capacity). From a start t the return runs over steps
    t … t+m−1, m ≤ ``n_step``: it stops after a step that ends the episode (``terminal`` or
    ``truncated``) and before a step not stored yet. The result has ``reward`` =
    Σ_{k<m} γ^k r_{t+k}, the last step's ``next_obs``, ``terminal`` and ``truncated``, and
    ``horizon`` = m, so a target bootstraps with γ^m·(1 − terminal)
    (``Transition.bootstrap_discount``); a truncation still bootstraps from the real last
    observation. Uncorrected: the steps after t were taken by older policies.
    """
    data, capacity = buffer.data, buffer.capacity
    start = _draw_slots(buffer, key, batch_size)
    offsets = jnp.arange(n_step, dtype=jnp.int32) * stride  # [n]
    slots = (start[:, None] + offsets) % capacity  # [B, n]
    newer = (buffer.insert_index - 1 - start) % capacity  # transitions stored after the start's
    stored = offsets <= newer[:, None]
    ended = jnp.maximum(data.terminal[slots], data.truncated[slots]) > 0.5
    ended_before = (jnp.cumsum(ended, axis=1) - ended) > 0
    used = stored & ~ended_before  # a prefix of the n steps, never empty
    horizon = jnp.sum(used, axis=1)
    weights = jnp.where(used, discount ** jnp.arange(n_step, dtype=jnp.float32), 0.0)
    last = jnp.take_along_axis(slots, (horizon - 1)[:, None], axis=1)[:, 0]
    return Transition(obs=data.obs[start], action=data.action[start],
                      reward=jnp.sum(weights * data.reward[slots], axis=1), next_obs=data.next_obs[last],
                      terminal=data.terminal[last], truncated=data.truncated[last],
                      horizon=horizon.astype(jnp.float32))
