"""Flax linen modules of the APAA paper, Appendix E (SPEC §1).

Every network is an MLP of ``hidden_sizes`` (paper: two layers of 256) with ReLU.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["MLP", "Critic", "TwinCritic", "GaussianPolicy", "DeterministicPolicy", "StateGate"]


class MLP(nn.Module):
    """ReLU hidden layers followed by a linear output layer of ``out_size`` units."""

    hidden_sizes: Sequence[int]
    out_size: int
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for size in self.hidden_sizes:
            x = nn.Dense(size)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.relu(x)
        return nn.Dense(self.out_size)(x)


class Critic(nn.Module):
    """Q(s, a): an MLP on concat(s, a) with a linear scalar head; returns [...]."""

    hidden_sizes: Sequence[int]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        return MLP(self.hidden_sizes, 1, self.layer_norm)(x)[..., 0]


class TwinCritic(nn.Module):
    """Two independent critics Q1 (ω¹) and Q2 (ω²); returns (q1, q2), each [...]."""

    hidden_sizes: Sequence[int]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        q1 = Critic(self.hidden_sizes, self.layer_norm, name="q1")(obs, action)
        q2 = Critic(self.hidden_sizes, self.layer_norm, name="q2")(obs, action)
        return q1, q2


class GaussianPolicy(nn.Module):
    """π_θ(·|s) = Normal(μ_θ(s), σ_θ(s)) with separate mean and scale MLPs.

    The mean head is tanh (SPEC §1) unless ``squash`` is set, in which case it is linear and
    the caller squashes the sample with tanh (the standard SAC head). The scale head is
    softplus plus ``min_scale``, a floor that keeps log π finite. Returns (mean, scale).
    """

    hidden_sizes: Sequence[int]
    action_size: int
    min_scale: float = 1e-4
    squash: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = MLP(self.hidden_sizes, self.action_size, name="mean")(obs)
        if not self.squash:
            mean = jnp.tanh(mean)
        scale = nn.softplus(MLP(self.hidden_sizes, self.action_size, name="scale")(obs)) + self.min_scale
        return mean, scale


class DeterministicPolicy(nn.Module):
    """μ(s) = tanh(MLP(s)), the DDPG / TD3 actor."""

    hidden_sizes: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden_sizes, self.action_size)(obs))


class StateGate(nn.Module):
    """A sigmoid scalar head on s: the ARV Λ_λ(s) or the ARW Γ_μ(s), in (0, 1); returns [...]."""

    hidden_sizes: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return nn.sigmoid(MLP(self.hidden_sizes, 1)(obs)[..., 0])
