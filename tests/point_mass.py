"""A toy task written with nothing of the package: a point mass on a plane. ``tests/test_env_registry.py`` and
``tests/test_plugins.py`` register it from outside the package, as a user's task is registered."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PointState:
    """The fields of ``brax.envs.base.State`` that ``apaa_jax.envs.VectorEnv`` reads."""

    pipeline_state: jax.Array
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)


class PointMass:
    """A unit mass on a plane pushed by a force in [−1, 1]² towards the origin: obs = (x, y, ẋ, ẏ), reward
    −(|x|² + 0.1·|ẋ|²), no termination (the registered time limit truncates). Written as
    ``apaa_jax.envs.Pendulum`` is, with nothing of the package."""

    action_size = 2
    dt = 0.1

    def reset(self, key: jax.Array) -> PointState:
        q = jnp.concatenate([jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0), jnp.zeros(2)])
        return PointState(q, q, jnp.zeros(()), jnp.zeros(()))

    def step(self, state: PointState, action: jax.Array) -> PointState:
        position, velocity = state.pipeline_state[:2], state.pipeline_state[2:]
        velocity = velocity + self.dt * jnp.clip(action, -1.0, 1.0)
        position = position + self.dt * velocity
        q = jnp.concatenate([position, velocity])
        reward = -(jnp.sum(position**2) + 0.1 * jnp.sum(velocity**2))
        return state.replace(pipeline_state=q, obs=q, reward=reward, done=jnp.zeros(()))
