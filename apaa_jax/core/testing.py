"""Helpers for tests and benchmarks: random data of the shapes the learners take, Adam's first
moment as the learners keep it, the Gaussian policy's sample written out by hand, a check that two
settings of one task's physics step alike, and a rollout of random actions that two envs of one
task can each run from the same resets."""

from __future__ import annotations

import math

import jax
import jax.flatten_util
import jax.numpy as jnp

from apaa_jax.core.types import Transition

__all__ = ["random_transitions", "first_adam_moment", "gaussian_sample_by_hand", "step_deviations", "random_rollout"]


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
        truncated=jnp.zeros((batch,), jnp.float32),
    )


def first_adam_moment(grads) -> jax.Array:
    """Adam's first moment after one step from zero, (1 − b1)·g = 0.1·g, laid out as
    ``agents.common.adam`` keeps it: one flat vector of ``grads``' leaves in tree order."""
    flat, _ = jax.flatten_util.ravel_pytree(grads)
    return 0.1 * flat


def gaussian_sample_by_hand(mean: jax.Array, scale: jax.Array, key: jax.Array, squash: bool):
    """(a, log π(a|s)) of the Gaussian policy head written out from the densities, as a reference for
    ``agents.common.sample_gaussian`` that shares none of its code (docs/algorithm.md#the-policy-head).

    u = mean + scale·ε with ε ~ N(0, 1) drawn by ``key`` as the learners draw it; log N(u; mean, scale) =
    Σ[−ε²/2 − log σ − log(2π)/2] over the action dimensions. Squashed: a = tanh(u) and, by the change of
    variables, log π(a|s) = log N(u) − Σ log(1 − tanh²u); the literal head: a = u. Differentiable; the
    plain ``log1p(−tanh²u)`` holds float32 precision only while |u| stays below about 4.
    """
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + scale * eps
    log_density = jnp.sum(-0.5 * jnp.square(eps) - jnp.log(scale) - 0.5 * math.log(2.0 * math.pi), axis=-1)
    if not squash:
        return u, log_density
    return jnp.tanh(u), log_density - jnp.sum(jnp.log1p(-jnp.square(jnp.tanh(u))), axis=-1)


def step_deviations(reference, others, num_envs: int, steps: int, key: jax.Array) -> dict[str, jax.Array]:
    """Along a rollout of the ``VectorEnv`` ``reference`` (``num_envs`` envs, uniform random actions,
    auto-reset), what each env of ``others`` (the same task, other settings) makes of the same state
    and action in one step. Per step, the largest absolute difference from the reference's next
    observation (``obs`` [steps, len(others)]) and reward (``reward``, likewise), and the largest
    magnitude of the reference's next observation (``obs_scale`` [steps]). Jitted; callers reduce."""

    @jax.jit
    def rollout(key):
        def body(state, k):
            action = jax.random.uniform(k, (num_envs, reference.action_size), minval=-1.0, maxval=1.0)
            next_state, transition, _ = reference.step(state, action)
            stepped = [jax.vmap(other.env.step)(state.sim, action) for other in others]
            return next_state, dict(
                obs=jnp.stack([jnp.max(jnp.abs(s.obs - transition.next_obs)) for s in stepped]),
                reward=jnp.stack([jnp.max(jnp.abs(s.reward - transition.reward)) for s in stepped]),
                obs_scale=jnp.max(jnp.abs(transition.next_obs)))
        return jax.lax.scan(body, reference.reset(jax.random.split(key, num_envs)), jax.random.split(key, steps))[1]

    return rollout(key)


def random_rollout(env, batch: tuple[int, ...], steps: int, key: jax.Array):
    """``steps`` steps of the ``VectorEnv`` ``env`` with uniform random actions in [−1, 1], from fresh
    resets of a batch of shape ``batch`` (auto-reset): (the reset observations, the transitions
    stacked [steps, *batch], the final state). Jitted; one ``key`` gives every env of a task the
    same resets and actions, so two settings (e.g. two physics) can be compared step by step."""

    @jax.jit
    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(jax.random.split(k_reset, math.prod(batch)).reshape(*batch, 2))

        def body(state, k):
            action = jax.random.uniform(k, (*batch, env.action_size), minval=-1.0, maxval=1.0)
            state, transition, _ = env.step(state, action)
            return state, transition

        final, transitions = jax.lax.scan(body, state, jax.random.split(k_act, steps))
        return state.sim.obs, transitions, final

    return rollout(key)
