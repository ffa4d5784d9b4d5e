"""A cheap task: Gym's Pendulum-v1 swing-up in pure JAX, the env of the learning tests and the smallest
example of what a task's env is (``apaa_jax.envs.EnvSpec``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Pendulum"]


@struct.dataclass
class _SimpleState:
    """Matches the fields of ``brax.envs.base.State`` that the wrapper reads."""

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)


class Pendulum:
    """Swing-up pendulum with the dynamics and reward of Gym's Pendulum-v1, in pure JAX.

    obs = (cos θ, sin θ, θ̇); action in [−1, 1] scaled to a torque of ±2; reward
    −(θ² + 0.1·θ̇² + 0.001·u²); never terminates (only truncated by the time limit).
    A random policy scores about −1,200 per 200-step episode; a swung-up one about −150.
    Compiles in a second on CPU, which makes it the env of the learning tests.
    """

    observation_size = 3
    action_size = 1
    max_torque, max_speed, dt, g = 2.0, 8.0, 0.05, 10.0

    def reset(self, key: jax.Array) -> _SimpleState:
        k_th, k_vel = jax.random.split(key)
        th = jax.random.uniform(k_th, (), minval=-jnp.pi, maxval=jnp.pi)
        vel = jax.random.uniform(k_vel, (), minval=-1.0, maxval=1.0)
        q = jnp.stack([th, vel])
        return _SimpleState(q, self._obs(q), jnp.zeros(()), jnp.zeros(()))

    def step(self, state: _SimpleState, action: jax.Array) -> _SimpleState:
        th, vel = state.pipeline_state
        u = self.max_torque * jnp.clip(action[0], -1.0, 1.0)
        angle = (th + jnp.pi) % (2 * jnp.pi) - jnp.pi
        reward = -(angle**2 + 0.1 * vel**2 + 0.001 * u**2)
        vel = jnp.clip(vel + (3 * self.g / 2 * jnp.sin(th) + 3.0 * u) * self.dt, -self.max_speed, self.max_speed)
        q = jnp.stack([th + vel * self.dt, vel])
        return state.replace(pipeline_state=q, obs=self._obs(q), reward=reward, done=jnp.zeros(()))

    @staticmethod
    def _obs(q: jax.Array) -> jax.Array:
        return jnp.stack([jnp.cos(q[0]), jnp.sin(q[0]), q[1]])
