"""A uniform sample of the simulator states the collector visits, each with the action taken in it:
the (state, action) pairs the buffer-state value bias rolls out from (docs/algorithm.md#value-bias).

One ``Reservoir`` per seed (vmap it over the seed axis), on the device beside the replay buffer and
carried, and checkpointed, with it. Filled by reservoir sampling (Vitter's Algorithm R) over every
state offered: the first K fill the slots; the state at (0-based) place p ≥ K draws one of the places
0 … p uniformly and, if the draw is one of the K slots, replaces that slot's pair. After N states
each of them is held with probability K/N, whatever their order.
A batch of states (one vectorised env step) is taken as if offered one after another: every state
draws its place independently of what the slots hold, so the batch's outcome is that of the sequence
once each slot keeps the last state of the batch that drew it (``add``).

A state is kept whole (an MJX task's pipeline state with its observation and info, pendulum's
angle and speed), so a rollout starts from it exactly: packed as one row per dtype, the leaves of
that dtype side by side (``Packing``), so that an insertion is a few scatters rather than one per
leaf (an MJX state has about a hundred), and unpacked back bit for bit (no conversion).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["Packing", "packing", "pack", "unpack", "Reservoir", "init", "add", "held"]


@dataclasses.dataclass(frozen=True)
class Packing:
    """How one state's leaves sit in its packed rows: the tree's structure, and per leaf its dtype,
    shape, and the offset and size of its slice of that dtype's row. ``widths``: each row's length."""

    treedef: Any
    leaves: tuple[tuple[str, tuple[int, ...], int, int], ...]  # (dtype, shape, offset, size)
    widths: tuple[tuple[str, int], ...]


def packing(states: Any, batch_ndim: int) -> Packing:
    """The ``Packing`` of the states ``states`` (arrays, tracers or shapes) with ``batch_ndim`` leading batch axes."""
    leaves, treedef = jax.tree.flatten(states)
    widths: dict[str, int] = {}
    placed = []
    for x in leaves:
        dtype, shape = np.dtype(x.dtype).name, tuple(x.shape[batch_ndim:])
        size = math.prod(shape)
        placed.append((dtype, shape, widths.get(dtype, 0), size))
        widths[dtype] = widths.get(dtype, 0) + size
    return Packing(treedef, tuple(placed), tuple((d, w) for d, w in widths.items() if w))


def pack(spec: Packing, states: Any, batch_ndim: int) -> dict[str, jax.Array]:
    """``states`` (``batch_ndim`` leading axes) as one row per dtype: ``{dtype: [*batch, width]}``."""
    leaves = jax.tree.leaves(states)
    batch = leaves[0].shape[:batch_ndim] if leaves else ()
    parts: dict[str, list[jax.Array]] = {}
    for x, (dtype, _, _, size) in zip(leaves, spec.leaves):
        if size:
            parts.setdefault(dtype, []).append(x.reshape(*batch, size))
    return {dtype: jnp.concatenate(parts[dtype], axis=-1) for dtype, _ in spec.widths}


def unpack(spec: Packing, rows: dict[str, jax.Array]) -> Any:
    """The states of packed ``rows`` ({dtype: [*batch, width]}), exactly as they were packed."""
    batch = next(iter(rows.values())).shape[:-1] if rows else ()
    leaves = [rows[dtype][..., offset:offset + size].reshape(*batch, *shape) if size
              else jnp.zeros((*batch, *shape), dtype) for dtype, shape, offset, size in spec.leaves]
    return jax.tree.unflatten(spec.treedef, leaves)


@struct.dataclass
class Reservoir:
    """K (state, action) pairs: ``states`` packed ({dtype: [K, width]}, ``Packing``), ``action`` [K, A],
    and ``offered``, the states offered so far (the first min(offered, K) slots hold a pair)."""

    states: dict[str, jax.Array]
    action: jax.Array
    offered: jax.Array

    @property
    def capacity(self) -> int:
        return self.action.shape[-2]


def init(spec: Packing, capacity: int, action_size: int) -> Reservoir:
    """An empty reservoir of ``capacity`` pairs for states of ``spec``."""
    return Reservoir(states={dtype: jnp.zeros((capacity, width), dtype) for dtype, width in spec.widths},
                     action=jnp.zeros((capacity, action_size), jnp.float32), offered=jnp.zeros((), jnp.int32))


def add(reservoir: Reservoir, spec: Packing, states: Any, action: jax.Array, key: jax.Array) -> Reservoir:
    """The reservoir after the states ``states`` (one leading batch axis N) and the actions taken in
    them ``action`` [N, A] are offered in turn (Algorithm R, the module docstring)."""
    n, capacity = action.shape[0], reservoir.capacity
    place = reservoir.offered + jnp.arange(n, dtype=jnp.int32)  # each state's 0-based place among all offered
    drawn = jax.random.randint(key, (n,), 0, place + 1)  # uniform over the places so far, its own included
    slot = jnp.where(place < capacity, place, drawn)
    kept = slot < capacity
    order = jnp.arange(n, dtype=jnp.int32)
    # a slot drawn twice in the batch keeps the later state, as it would offered one after the other
    last = jnp.full((capacity,), -1, jnp.int32).at[jnp.where(kept, slot, capacity)].max(order, mode="drop")
    target = jnp.where(kept & (last[jnp.minimum(slot, capacity - 1)] == order), slot, capacity)  # capacity: dropped
    rows = pack(spec, states, 1)
    return Reservoir(
        states={dtype: store.at[target].set(rows[dtype], mode="drop") for dtype, store in reservoir.states.items()},
        action=reservoir.action.at[target].set(action.astype(reservoir.action.dtype), mode="drop"),
        offered=reservoir.offered + n)


def held(reservoir: Reservoir) -> jax.Array:
    """Which slots hold a pair [K]: the first min(offered, K)."""
    return jnp.arange(reservoir.capacity) < reservoir.offered
