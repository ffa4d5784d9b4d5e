"""The seed axis spread over devices: a ``Mesh`` with one ``seeds`` axis, one program.

Every carried array of the trainer (agent states, replay buffers, env states, keys) has the
seeds as its leading axis; with ``D`` devices each holds ``num_seeds / D`` consecutive seeds
(``NamedSharding(mesh, P("seeds"))``), and XLA's SPMD partitioner runs the vmapped seeds of
one jitted epoch on their own devices. Seeds never exchange data, so the only cross-device
traffic is the one-bit "did any episode end" of the auto-reset and the small per-epoch
summaries, which are returned replicated so that every process can read them.

Under ``jax.distributed`` (several processes) the mesh spans the devices of all processes
(``jax.devices()``); each process holds the seeds of its own devices.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from apaa_jax.core.errors import ConfigError

__all__ = ["SEEDS", "seed_mesh", "seed_sharding", "replicated", "state_shardings", "local_seeds", "with_sharding",
           "host_value"]

SEEDS = "seeds"


def _chosen_devices(devices: Sequence[int]) -> list[jax.Device]:
    """The devices a run uses: all of them, or (one process only) the local ones with these ids."""
    if not devices:
        return list(jax.devices())
    if jax.process_count() > 1:
        raise ConfigError("devices: choosing devices is not supported with several processes "
                          "(each process uses all of its local devices); leave devices unset")
    local = {d.id: d for d in jax.local_devices()}
    unknown = [i for i in devices if i not in local]
    if unknown or len(set(devices)) != len(devices):
        raise ConfigError(f"devices: {list(devices)} must be distinct ids of this machine's devices "
                          f"{sorted(local)} ({jax.default_backend()})")
    return [local[i] for i in devices]


def seed_mesh(num_seeds: int, devices: Sequence[int] = ()) -> Mesh:
    """A one-axis mesh over the run's devices; ConfigError if the seeds cannot be split evenly."""
    chosen = _chosen_devices(devices)
    if num_seeds % len(chosen):
        fits = [n for n in range(len(chosen), 0, -1) if num_seeds % n == 0][0]
        raise ConfigError(
            f"num_seeds: {num_seeds} seeds cannot be split evenly over {len(chosen)} devices; use a multiple of "
            f"{len(chosen)} seeds, or fewer devices (e.g. devices={','.join(str(d.id) for d in chosen[:fits])})")
    return Mesh(np.array(chosen), (SEEDS,))


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (seed) axis split over the mesh."""
    return NamedSharding(mesh, PartitionSpec(SEEDS))


def replicated(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh, PartitionSpec())


def state_shardings(mesh: Mesh, abstract: Any) -> Any:
    """Per leaf of a carried state: seed-sharded if it has a leading axis, replicated if scalar."""
    return jax.tree.map(lambda x: seed_sharding(mesh) if len(x.shape) else replicated(mesh), abstract)


def with_sharding(abstract: Any, shardings: Any) -> Any:
    """``abstract`` (shapes and dtypes) as ``ShapeDtypeStruct``s carrying ``shardings``: a restore target."""
    return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), abstract, shardings)


def local_seeds(mesh: Mesh, num_seeds: int) -> list[int]:
    """The seed indices held by this process's devices (all of them with one process)."""
    per_device = num_seeds // mesh.size
    return [j * per_device + i for j, device in enumerate(mesh.devices.flat)
            if device.process_index == jax.process_index() for i in range(per_device)]


def host_value(x: jax.Array) -> np.ndarray:
    """The whole value of ``x`` as a numpy array on this process, also when other processes hold parts."""
    if x.is_fully_addressable:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))
