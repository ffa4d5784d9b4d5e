"""Flax linen modules of the APAA paper, Appendix E (docs/algorithm.md, 'The networks').

Every network is an MLP of ``hidden_sizes`` (paper: two layers of 256) with ReLU.

Every module takes a ``dtype``, the dtype of its matmuls and activations (``agent.compute_dtype``;
docs/algorithm.md#the-networks). Its parameters are float32 whatever ``dtype`` is (so are the
optimiser states), LayerNorm computes in float32, and every module's outputs are float32, so the
losses, log-probabilities and targets computed from them are too: an output layer multiplies in
``dtype`` but its result is not rounded to it (float32 accumulation and bias), nor is its backward
pass. With the default float32 no cast is made at all.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["MLP", "EnsembleTrunk", "EnsembleHead", "Critic", "TwinCritic", "GaussianPolicy", "APAAActor",
           "DeterministicPolicy", "compute_dtype"]

_COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str) -> Any:
    """The jnp dtype of an ``agent.compute_dtype`` value: ``float32`` or ``bfloat16``."""
    try:
        return _COMPUTE_DTYPES[name]
    except KeyError:
        raise ValueError(f"agent.compute_dtype: must be one of {', '.join(_COMPUTE_DTYPES)}; got {name!r}") from None


def _cast(x: jax.Array, dtype: Any) -> jax.Array:
    """``x`` as ``dtype``; ``x`` itself, no operation, when it has that dtype already."""
    return x if x.dtype == dtype else x.astype(dtype)


def _float32_result_dot(lhs, rhs, dimension_numbers, precision=None, *, dtype):
    """``lax.dot_general`` of ``lhs`` and ``rhs`` cast to ``dtype``, its result float32: an output layer's
    matmul (``nn.Dense(dot_general=...)``), whose value is not rounded to ``dtype`` (a Q of -800 in bf16
    is a multiple of 4)."""
    return jax.lax.dot_general(_cast(lhs, dtype), _cast(rhs, dtype), dimension_numbers, precision=precision,
                               preferred_element_type=jnp.float32)


class MLP(nn.Module):
    """ReLU hidden layers followed by a linear output layer of ``out_size`` units."""

    hidden_sizes: Sequence[int]
    out_size: int
    layer_norm: bool = False
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for size in self.hidden_sizes:
            x = nn.Dense(size, dtype=self.dtype, param_dtype=jnp.float32)(x)
            if self.layer_norm:
                x = nn.LayerNorm(dtype=jnp.float32)(x)  # float32 statistics and output
            x = nn.relu(x)
        # the output layer: matmul in dtype, its result and the bias added to it float32
        dot = functools.partial(_float32_result_dot, dtype=self.dtype)
        return nn.Dense(self.out_size, dtype=jnp.float32, param_dtype=jnp.float32, dot_general=dot)(x)


def _members_linear(module: nn.Module, x: jax.Array, num_members: int, out_size: int, kernel_name: str,
                    bias_name: str, shared_input: bool = False, dtype: Any = jnp.float32,
                    result_dtype: Any = None) -> jax.Array:
    """``num_members`` linear layers as one batched matmul, their parameters ``module``'s
    [num_members, in, out_size] kernel and [num_members, out_size] bias: member m maps slice m of
    x [num_members, ..., in], or with ``shared_input`` all of x [..., in], to [num_members, ..., out_size].
    The parameters are float32; x and kernel are cast to ``dtype`` for the matmul, whose result and bias
    are ``result_dtype`` (default ``dtype``, as ``nn.Dense(dtype=dtype)``; float32 for an output layer)."""
    result_dtype = dtype if result_dtype is None else result_dtype
    kernel = module.param(kernel_name, nn.initializers.lecun_normal(batch_axis=(0,)), (num_members, x.shape[-1], out_size))
    y = jnp.einsum("...i,mio->m...o" if shared_input else "m...i,mio->m...o", _cast(x, dtype), _cast(kernel, dtype),
                   preferred_element_type=result_dtype)
    bias = _cast(module.param(bias_name, nn.initializers.zeros, (num_members, out_size)), result_dtype)
    return y + bias.reshape((num_members,) + (1,) * (y.ndim - 2) + (out_size,))


class EnsembleTrunk(nn.Module):
    """``num_members`` independent ReLU MLPs (no output layer) on one input, run as one batched
    computation: each layer is a single batched matmul instead of ``num_members`` small ones,
    which is what makes a batch-256 update fast on a GPU. Returns [num_members, ..., hidden].
    """

    hidden_sizes: Sequence[int]
    num_members: int
    layer_norm: bool = False
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, size in enumerate(self.hidden_sizes):
            x = _members_linear(self, x, self.num_members, size, f"kernel_{i}", f"bias_{i}", shared_input=i == 0,
                                dtype=self.dtype)
            if self.layer_norm:  # per-member scale and offset, as separate LayerNorms would have; in float32
                x = nn.LayerNorm(use_bias=False, use_scale=False, dtype=jnp.float32)(x)
                shape = (self.num_members,) + (1,) * (x.ndim - 2) + (size,)
                x = x * self.param(f"ln_scale_{i}", nn.initializers.ones, (self.num_members, size)).reshape(shape)
                x = x + self.param(f"ln_bias_{i}", nn.initializers.zeros, (self.num_members, size)).reshape(shape)
            x = nn.relu(x)
        return _cast(x, jnp.float32)


class Critic(nn.Module):
    """Q(s, a): an MLP on concat(s, a) with a linear head: a scalar [...], or with ``atoms`` = K > 0 the
    logits [..., K] of a categorical distribution (the c51 critic; docs/algorithm.md#the-distributional-critic)."""

    hidden_sizes: Sequence[int]
    layer_norm: bool = False
    dtype: Any = jnp.float32
    atoms: int = 0

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        out = MLP(self.hidden_sizes, max(self.atoms, 1), self.layer_norm, self.dtype)(x)
        return out if self.atoms else out[..., 0]


class TwinCritic(nn.Module):
    """Two independent critics Q1 (ω¹) and Q2 (ω²) on concat(s, a), computed as one ensemble.

    Returns (q1, q2), each [...], or with ``atoms`` = K > 0 each critic's logits [..., K] (``Critic``).
    Member m's parameters are slice m of every leaf.
    """

    hidden_sizes: Sequence[int]
    layer_norm: bool = False
    dtype: Any = jnp.float32
    atoms: int = 0

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = jnp.concatenate([obs, action], axis=-1)
        h = EnsembleTrunk(self.hidden_sizes, 2, self.layer_norm, self.dtype)(x)
        out = EnsembleHead(2, max(self.atoms, 1), self.dtype, name="heads")(h)
        q1, q2 = out if self.atoms else out[..., 0]
        return q1, q2


class EnsembleHead(nn.Module):
    """``num_members`` linear layers, member m applied to slice m of its input, as one batched
    matmul: [num_members, ..., in] → [num_members, ..., out_size]. The output layers of an
    ``EnsembleTrunk``: one device operation (and one for its gradient) instead of one per member.
    """

    num_members: int
    out_size: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        return _members_linear(self, x, self.num_members, self.out_size, "kernel", "bias", dtype=self.dtype,
                               result_dtype=jnp.float32)


def _gaussian_heads(h, action_size, min_scale, squash, dtype):
    """Mean and scale of the Gaussian policy from the hidden features h [2, ..., H] of its mean
    (member 0) and scale (member 1) MLPs: tanh mean (linear if ``squash``), softplus scale + floor,
    both in float32 (the heads' outputs are)."""
    mean, scale = EnsembleHead(2, action_size, dtype, name="mean_scale_heads")(h)
    if not squash:
        mean = jnp.tanh(mean)
    return mean, nn.softplus(scale) + min_scale


class GaussianPolicy(nn.Module):
    """π_θ(·|s) = Normal(μ_θ(s), σ_θ(s)) with separate mean and scale MLPs (one 2-member ensemble).

    The mean head is tanh (the paper's) unless ``squash`` is set, in which case it is linear and
    the caller squashes the sample with tanh (the standard SAC head; docs/algorithm.md#the-policy-head).
    The scale head is softplus plus ``min_scale``, a floor that keeps log π finite. Returns (mean, scale).
    """

    hidden_sizes: Sequence[int]
    action_size: int
    min_scale: float = 1e-4
    squash: bool = False
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = EnsembleTrunk(self.hidden_sizes, 2, dtype=self.dtype)(obs)
        return _gaussian_heads(h, self.action_size, self.min_scale, self.squash, self.dtype)


class APAAActor(nn.Module):
    """The APAA actor (θ, λ, μ): policy mean and scale MLPs, the ARV Λ_λ(s) and the ARW Γ_μ(s).

    Four independent MLPs on s (paper, Appendix E) computed as one 4-member ensemble; heads: tanh mean
    (linear if ``squash``), softplus scale + ``min_scale``, sigmoid Λ, sigmoid Γ.
    Returns (mean [..., A], scale [..., A], lam [...], gate [...]).
    """

    hidden_sizes: Sequence[int]
    action_size: int
    min_scale: float = 1e-4
    squash: bool = False
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array):
        h = EnsembleTrunk(self.hidden_sizes, 4, dtype=self.dtype)(obs)
        mean, scale = _gaussian_heads(h[:2], self.action_size, self.min_scale, self.squash, self.dtype)
        lam, gate = nn.sigmoid(EnsembleHead(2, 1, self.dtype, name="lam_gate_heads")(h[2:])[..., 0])
        return mean, scale, lam, gate


class DeterministicPolicy(nn.Module):
    """μ(s) = tanh(MLP(s)), the DDPG / TD3 actor."""

    hidden_sizes: Sequence[int]
    action_size: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden_sizes, self.action_size, dtype=self.dtype)(obs))

