"""Data carried between the environment, the replay buffer and the learners."""

from __future__ import annotations

import jax
from flax import struct

__all__ = ["Transition"]


@struct.dataclass
class Transition:
    """One environment step (s, a, r, s', terminal); leaves share leading batch axes.

    ``next_obs`` is the real successor observation, also at the last step of an episode
    (never the observation the environment was reset to). ``terminal`` is 1.0 only for a
    true termination: a time-limit truncation stores 0.0 so the target bootstraps.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
