"""Several processes (hosts) as one run, through JAX's own multi-process runtime.

``initialize_from_env()`` calls ``jax.distributed.initialize`` when the launch says so:
``JAX_COORDINATOR_ADDRESS=host:port JAX_NUM_PROCESSES=N JAX_PROCESS_ID=i`` (the same three
values JAX's initializer takes; JAX itself reads only the first from the environment), or
``JAX_DISTRIBUTED=auto`` on clusters JAX detects by itself (SLURM, Cloud TPU, ...). The
seeds are then spread over the devices of all processes (``apaa_jax.training.sharding``); process 0
writes the run directory's shared files, every process writes its own shard's log.
"""

from __future__ import annotations

import os
from typing import Mapping

import jax
import numpy as np

from apaa_jax.core.errors import ConfigError

__all__ = ["initialize_from_env", "is_primary", "barrier", "agreed"]


def _int_var(env: Mapping[str, str], name: str) -> int:
    try:
        return int(env[name])
    except (KeyError, ValueError):
        raise ConfigError(f"{name}: a multi-process launch needs {name} as an integer "
                          f"(got {env.get(name)!r}); see the README's multi-host section") from None


def initialize_from_env(env: Mapping[str, str] | None = None) -> bool:
    """Join the multi-process runtime if the environment asks for it; True if it did.

    A launch JAX cannot join (a variable missing or malformed, ``JAX_DISTRIBUTED=auto`` where JAX
    detects no cluster) is a ConfigError naming the variable."""
    env = os.environ if env is None else env
    mode = env.get("JAX_DISTRIBUTED", "").strip().lower()
    if mode not in ("", "auto"):
        raise ConfigError(f"JAX_DISTRIBUTED: expected auto (a cluster JAX detects by itself) or unset; "
                          f"got {env['JAX_DISTRIBUTED']!r}")
    if mode == "auto":
        try:
            jax.distributed.initialize()
        except ValueError as err:  # what JAX raises where it detects no cluster (no coordinator address)
            raise ConfigError(f"JAX_DISTRIBUTED: auto found no cluster that JAX detects ({err}); elsewhere set "
                              f"JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID instead") from None
        return True
    if "JAX_NUM_PROCESSES" not in env:
        return False
    num_processes, process_id = _int_var(env, "JAX_NUM_PROCESSES"), _int_var(env, "JAX_PROCESS_ID")
    if not 0 <= process_id < num_processes:
        raise ConfigError(f"JAX_PROCESS_ID: must be in [0, {num_processes - 1}]; got {process_id}")
    if not env.get("JAX_COORDINATOR_ADDRESS"):
        raise ConfigError("JAX_COORDINATOR_ADDRESS: a multi-process launch needs host:port of process 0")
    if num_processes > 1:
        jax.distributed.initialize(coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
                                   num_processes=num_processes, process_id=process_id)
    return num_processes > 1


def is_primary() -> bool:
    """Process 0: the one that writes the run directory's shared files."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Wait until every process got here (nothing to wait for with one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def agreed(flag: bool) -> bool:
    """Process 0's ``flag`` on every process (a decision all of them must take together)."""
    if jax.process_count() == 1:
        return flag
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.bool_(flag)))
