"""Helpers for tests and benchmarks: random data of the shapes the learners take."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from apaa_jax.types import Transition

__all__ = ["random_transitions"]


def random_transitions(key: jax.Array, batch: int, obs_size: int, action_size: int,
                       terminal_rate: float = 0.1) -> Transition:
    """A batch of random transitions: normal observations and rewards, uniform actions in [−1, 1]."""
    k = jax.random.split(key, 5)
    return Transition(
        obs=jax.random.normal(k[0], (batch, obs_size)),
        action=jax.random.uniform(k[1], (batch, action_size), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (batch,)),
        next_obs=jax.random.normal(k[3], (batch, obs_size)),
        terminal=(jax.random.uniform(k[4], (batch,)) < terminal_rate).astype(jnp.float32),
    )
