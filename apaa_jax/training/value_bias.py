"""The value-bias statistics (docs/algorithm.md#value-bias), as pure functions of rollout arrays.

The trainer's programs roll out the policy and record what these take: ``trainer.evaluate_fn``
the evaluation episodes from reset states (``value_bias``, the reset-state bias) and
``trainer.buffer_bias_fn`` rollouts from the reservoir's stored (state, action) pairs
(``buffer_value_bias``, the buffer-state bias, the paper's Fig. 5). Both compare the learner's
Q(s, a) with the discounted return G of the rollout (``returns_to_go``), hard and soft, over the
steps whose G is exact up to γ^h < 1e-2 (``discount_horizon``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["returns_to_go", "discount_horizon", "masked_mean", "value_bias", "buffer_value_bias"]

# A return-to-go truncated after h steps is exact up to γ^h; the bias counts it as exact below this.
HORIZON_TOLERANCE = 1e-2


def returns_to_go(reward: jax.Array, terminal: jax.Array, alive: jax.Array, bonus: jax.Array,
                  gamma: float) -> tuple[jax.Array, jax.Array]:
    """The discounted return-to-go G_t and the soft one G^soft_t of rollouts, along the leading (time) axis.

    G_t = alive_t·(r_t + γ(1 − terminal_t)·G_{t+1}) and G^soft_t = alive_t·(r_t + γ(1 − terminal_t)·V_{t+1}),
    V_t = alive_t·(bonus_t + G^soft_t): the soft return adds the entropy term ``bonus`` of every later
    state, as a soft Q(s_t, a_t) does (docs/algorithm.md#value-bias). All arrays are [T, ...] floats, 0/1
    for ``terminal`` and ``alive``; zero ``bonus`` gives G^soft = G.
    """
    def step(carry, r):
        g_next, soft_value_next = carry
        reward, terminal, alive, bonus = r
        g = alive * (reward + gamma * (1.0 - terminal) * g_next)
        g_soft = alive * (reward + gamma * (1.0 - terminal) * soft_value_next)
        return (g, alive * (bonus + g_soft)), (g, g_soft)

    zeros = jnp.zeros_like(reward[0])
    _, (g, g_soft) = jax.lax.scan(step, (zeros, zeros), (reward, terminal, alive, bonus), reverse=True)
    return g, g_soft


def discount_horizon(discount: float, tolerance: float = HORIZON_TOLERANCE) -> int:
    """Steps h after which γ^h < ``tolerance``: the truncated tail of a return-to-go is negligible
    (h = 459 at γ = 0.99). The length of the buffer-state bias's rollouts, and the steps an
    evaluation step of the reset-state bias needs left before the time limit."""
    if discount <= 0.0:
        return 1
    if discount >= 1.0:
        return 2**30
    return math.ceil(math.log(tolerance) / math.log(discount))


def masked_mean(x: jax.Array, valid: jax.Array, axis) -> jax.Array:
    """The mean of ``x`` over ``axis`` where ``valid``; NaN where nothing is."""
    count = jnp.sum(valid, axis=axis)
    mean = jnp.sum(jnp.where(valid, x, 0.0), axis=axis) / jnp.maximum(count, 1)
    return jnp.where(count > 0, mean, jnp.nan)


def _bias_statistics(q: jax.Array, g: jax.Array, g_soft: jax.Array, valid: jax.Array, axis
                     ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The mean and spread of Q − G, and the mean of Q − G^soft, over ``axis`` where ``valid``; NaN where
    nothing is."""
    bias = masked_mean(q - g, valid, axis)
    centred = q - g - jnp.expand_dims(bias, axis)
    spread = jnp.sqrt(jnp.maximum(masked_mean(centred ** 2, valid, axis), 0.0))
    return bias, spread, masked_mean(q - g_soft, valid, axis)


def value_bias(q: jax.Array, reward: jax.Array, terminal: jax.Array, alive: jax.Array, bonus: jax.Array,
               gamma: float) -> dict[str, jax.Array]:
    """The reset-state value bias of evaluation rollouts (docs/algorithm.md#value-bias): per seed, the
    mean and spread of Q(s_t, a_t) − G_t, and the mean of Q(s_t, a_t) − G^soft_t (``returns_to_go``),
    over the steps whose discounted return-to-go G_t is exact up to γ^h < 1e-2 (``discount_horizon``):
    the episode terminated, or at least h steps remained before the time limit (the rollouts'
    length T). NaN where no step qualifies.

    Arrays are [T, S, N] (time, seeds, episodes): ``q`` the critic's value of the action taken,
    ``reward`` zero once the episode is over, ``terminal`` and ``alive`` booleans, ``bonus`` the
    entropy term of each state (zeros: the soft bias is the hard one). Returns ``value_bias``,
    ``value_bias_std`` and ``value_bias_soft``, each [S].
    """
    length = reward.shape[0]
    g, g_soft = returns_to_go(reward, terminal.astype(jnp.float32), alive.astype(jnp.float32), bonus, gamma)
    terminated = jnp.any(terminal, axis=0)  # [S, N]
    steps_left = length - jnp.arange(length)[:, None, None]
    valid = alive & (terminated[None] | (steps_left >= discount_horizon(gamma)))
    bias, spread, soft_bias = _bias_statistics(q, g, g_soft, valid, (0, 2))
    return dict(value_bias=bias, value_bias_std=spread, value_bias_soft=soft_bias)


def buffer_value_bias(q: jax.Array, reward: jax.Array, terminal: jax.Array, alive: jax.Array, bonus: jax.Array,
                      held: jax.Array, gamma: float) -> dict[str, jax.Array]:
    """The buffer-state value bias of rollouts from stored (state, action) pairs
    (docs/algorithm.md#value-bias): per seed, the mean discounted return G_0 of the rollouts, the mean
    and spread of Q(s, a) − G_0 and the mean of Q(s, a) − G^soft_0 (``returns_to_go``), over the pairs
    ``held``. NaN where none is.

    ``q`` [S, K] is the learner's value of each pair, ``held`` [S, K] which pairs there are; the
    rollout arrays are [T, S, K] as ``value_bias`` takes them, step 0 the pair's own action, T the
    truncation horizon. Returns ``return``, ``bias``, ``bias_std`` and ``bias_soft``, each [S].
    """
    g, g_soft = returns_to_go(reward, terminal.astype(jnp.float32), alive.astype(jnp.float32), bonus, gamma)
    bias, spread, soft_bias = _bias_statistics(q, g[0], g_soft[0], held, 1)
    return dict(bias=bias, bias_std=spread, bias_soft=soft_bias, **{"return": masked_mean(g[0], held, 1)})
