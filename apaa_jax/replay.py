"""An on-device ring buffer of transitions, one per seed (vmap it over the seed axis).

Insertion writes at a moving index (modulo the capacity): no roll or copy of the whole
array, so a full buffer costs the same to write as an empty one. Sampling is uniform
over the transitions stored so far.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from apaa_jax.types import Transition

__all__ = ["ReplayBuffer", "init_buffer", "add", "sample", "transition_bytes", "buffer_bytes"]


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
                      next_obs=obs, terminal=scalar)


def transition_bytes(obs_size: int, action_size: int) -> int:
    """Bytes of one stored transition (float32 leaves)."""
    return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(_example(obs_size, action_size)))


def buffer_bytes(capacity: int, obs_size: int, action_size: int) -> int:
    return capacity * transition_bytes(obs_size, action_size)


def init_buffer(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), _example(obs_size, action_size))
    return ReplayBuffer(data=data, insert_index=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: ReplayBuffer, batch: Transition, where: jax.Array | bool = True) -> ReplayBuffer:
    """Write a batch of transitions (leading axis N ≤ capacity) at the ring's insert index.

    ``where`` (a traced bool) makes the write conditional without a ``cond``: if false the slots
    are rewritten with what they hold and the index and size stay, so the buffer is unchanged."""
    n = batch.reward.shape[0]
    capacity = buffer.capacity
    if n > capacity:
        raise ValueError(f"cannot add {n} transitions to a buffer of capacity {capacity}")
    slots = (buffer.insert_index + jnp.arange(n, dtype=jnp.int32)) % capacity

    def write(store, x):
        x = x.astype(store.dtype)
        return store.at[slots].set(x if where is True else jnp.where(where, x, store[slots]))

    data = jax.tree.map(write, buffer.data, batch)
    if where is not True:
        n = jnp.where(where, n, 0)
    return ReplayBuffer(
        data=data,
        insert_index=(buffer.insert_index + n) % capacity,
        size=jnp.minimum(buffer.size + n, capacity),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly, with replacement, from those stored."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda store: store[idx], buffer.data)
