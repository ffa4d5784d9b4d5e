"""Data carried between the environment, the replay buffer and the learners."""

from __future__ import annotations

import jax
from flax import struct

__all__ = ["Transition"]


@struct.dataclass
class Transition:
    """One environment step (s, a, r, s', terminal, truncated); leaves share leading batch axes.

    ``next_obs`` is the real successor observation, also at the last step of an episode
    (never the observation the environment was reset to). ``terminal`` is 1.0 only for a
    true termination: a time-limit truncation stores 0.0 there, so the target bootstraps, and
    1.0 in ``truncated`` (an n-step return stops at either; ``apaa_jax.core.replay.sample_n_step``).

    ``horizon`` is set only on a batch drawn with n-step returns: the env steps m ≤ n between
    ``obs`` and ``next_obs``, with ``reward`` their discounted sum. ``None`` means one step
    (what the buffer stores, and the paper's target).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
    truncated: jax.Array
    horizon: jax.Array | None = None

    def bootstrap_discount(self, gamma: float) -> jax.Array:
        """The factor of the bootstrapped value in a target: γ·(1 − terminal) for one step
        (the ``discount`` of ``apaa_jax.core.losses``, "already multiplied"; Eq. 8), γ^m·(1 − terminal) for m steps."""
        if self.horizon is None:
            return gamma * (1.0 - self.terminal)
        return gamma ** self.horizon * (1.0 - self.terminal)
