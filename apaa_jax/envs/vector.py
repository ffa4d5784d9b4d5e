"""Vectorised stepping with auto-reset that keeps each episode's real last observation.

``VectorEnv.step`` works on states with any leading batch shape (e.g. [seeds, envs]): it
steps every env, stores (s, a, r, s', terminal, truncated) with s' the true successor, tells a true
termination (``terminal``, no bootstrap) from a time-limit truncation (``truncated``,
bootstrapped), and resets the finished envs. The reset runs under ``lax.cond`` on "any env
finished", so a step where no episode ends pays no reset. Every carried leaf keeps the
dtype it had after ``reset`` (no weak types), so a scan over steps compiles once.

With ``start_pool=M`` each env draws M initial states from the task's reset distribution when
it is first reset and starts every later episode from one of them, picked uniformly: the
epoch's program then holds no reset of the simulator (a large part of the epoch's compile for
MJX's humanoid; BENCHMARKS.md). 0, the default, resets afresh.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from apaa_jax.core.types import Transition

__all__ = ["EnvState", "PooledEnvState", "StepInfo", "VectorEnv", "select_envs", "strongly_typed"]


@struct.dataclass
class EnvState:
    """One env's carried state: the simulator state, its time in the episode and a reset key."""

    sim: Any
    time: jax.Array
    episode_return: jax.Array
    key: jax.Array


@struct.dataclass
class PooledEnvState(EnvState):
    """An ``EnvState`` with its env's start pool (``VectorEnv(start_pool=M)``): M initial simulator
    states. A subclass, not a field of ``EnvState``, so that a state without a pool has ``EnvState``'s
    own tree, the one a checkpoint of a run without ``start_pool`` holds."""

    starts: Any


@struct.dataclass
class StepInfo:
    """Per-env flags of one step: which episodes ended and how (and their undiscounted return)."""

    terminal: jax.Array
    truncated: jax.Array
    episode_return: jax.Array


def strongly_typed(tree):
    """The same tree with every leaf strongly typed: a weakly typed leaf (one made from a Python
    scalar) in a scan's carry or a jitted program's state makes its next call retrace."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


def _cast_like(tree, reference):
    return jax.tree.map(lambda x, ref: jnp.asarray(x, dtype=ref.dtype), tree, reference)


def _vmap_n(fn: Callable, n: int) -> Callable:
    for _ in range(n):
        fn = jax.vmap(fn)
    return fn


def select_envs(mask: jax.Array, on_true, on_false):
    """Leafwise ``where`` with a mask over the leading batch axes: ``on_true`` where ``mask``, else ``on_false``."""
    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim))
        return jnp.where(m, a, b)
    return jax.tree.map(pick, on_true, on_false)


class VectorEnv:
    """A batch of independent copies of one task with auto-reset (see the module docstring)."""

    def __init__(self, env: Any, episode_length: int, name: str = "", start_pool: int = 0):
        if start_pool < 0:
            raise ValueError(f"start_pool: must be >= 0 (0 = a fresh reset per episode), got {start_pool}")
        self.env = env
        self.name = name
        self.episode_length = int(episode_length)
        self.start_pool = int(start_pool)
        self.action_size = int(env.action_size)
        self._batched = {}  # (function, batch rank) -> that function vmapped and jitted

    @functools.cached_property
    def obs_size(self) -> int:
        """The observation's length, from the shape of one env's reset (``jax.eval_shape``: traced
        once, for it alone, on first use; ~3 s of host time for MJX's humanoid on a CPU). A
        ``Trainer`` reads its own off its state's shapes (``Trainer.obs_size``) and so adds no such
        trace. Brax's own ``observation_size`` runs a reset eagerly, op by op (about a minute for an
        MJX task on a CPU)."""
        return int(jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs.shape[-1])

    def _batched_fn(self, fn: Callable, batch_ndim: int) -> Callable:
        """``fn`` (one env's reset or step) vmapped over ``batch_ndim`` leading axes, jitted.

        One jitted function per batch rank, so that each program that resets or steps a batch of
        one shape (init, the epoch's auto-reset, a cohort's programs) reuses one trace of MJX's
        reset or step instead of tracing and batching it anew (~4 s of host time each for humanoid
        on a CPU: ``benchmarks/bench_train.py --parts trace``). Inside a jitted program it is an
        inlined call. The task is read when first traced: change ``env.sys`` only before that."""
        if (fn, batch_ndim) not in self._batched:
            self._batched[fn, batch_ndim] = jax.jit(_vmap_n(fn, batch_ndim))
        return self._batched[fn, batch_ndim]

    def _reset_one(self, key: jax.Array) -> EnvState:
        k_reset, k_carry = jax.random.split(key)
        sim = strongly_typed(self.env.reset(k_reset))
        return EnvState(sim, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32), k_carry)

    def reset(self, keys: jax.Array, pool: bool = True) -> EnvState:
        """Fresh episodes, one per key; ``keys`` has shape [*batch, 2]. With a start pool (and
        ``pool``), each env also draws its ``start_pool`` initial states, the first of which it
        starts from (``auto_reset``); ``pool=False`` (evaluation, which never auto-resets) skips them."""
        batch_ndim = keys.ndim - 1
        if not (pool and self.start_pool):
            state = self._batched_fn(self._reset_one, batch_ndim)(keys)
        else:
            split = _vmap_n(jax.random.split, batch_ndim)(keys)  # [*batch, 2, 2]
            k_pool, k_carry = split[..., 0, :], split[..., 1, :]
            pool_keys = _vmap_n(lambda k: jax.random.split(k, self.start_pool), batch_ndim)(k_pool)
            # the pool folded into the last batch axis: MJX's reset batched at the batch's own rank
            # (each rank of vmap batches its trace once more: ~3 s of host time for humanoid on a CPU)
            flat = pool_keys.reshape(*keys.shape[:-2], -1, 2) if batch_ndim else pool_keys
            starts = self._batched_fn(self._reset_one, flat.ndim - 1)(flat).sim
            starts = jax.tree.map(lambda x: x.reshape(*keys.shape[:-1], self.start_pool, *x.shape[flat.ndim - 1:]),
                                  starts)
            first = jax.tree.map(lambda x: x[(slice(None),) * batch_ndim + (0,)], starts)
            state = PooledEnvState(first, jnp.zeros(keys.shape[:-1], jnp.int32),
                                   jnp.zeros(keys.shape[:-1], jnp.float32), k_carry, starts)
        return state

    def step(self, state: EnvState, action: jax.Array, auto_reset: bool = True
             ) -> tuple[EnvState, Transition, StepInfo]:
        """Step every env; returns (next state, transition, info).

        With ``auto_reset`` the finished envs start a new episode; without it they are left
        as they ended (evaluation masks them out and so compiles no reset).
        """
        batch_ndim = action.ndim - 1
        sim = self._batched_fn(self.env.step, batch_ndim)(state.sim, action)
        sim = _cast_like(sim, state.sim)
        time = state.time + 1
        terminal = sim.done > 0.5
        truncated = jnp.logical_and(time >= self.episode_length, jnp.logical_not(terminal))
        done = jnp.logical_or(terminal, truncated)
        episode_return = state.episode_return + sim.reward.astype(jnp.float32)
        transition = Transition(
            obs=state.sim.obs,
            action=action,
            reward=sim.reward.astype(jnp.float32),
            next_obs=sim.obs,  # the real successor, also when the episode ends here
            terminal=terminal.astype(jnp.float32),
            truncated=truncated.astype(jnp.float32),
        )
        info = StepInfo(terminal=terminal, truncated=truncated, episode_return=episode_return)
        stepped = state.replace(sim=sim, time=time, episode_return=episode_return)  # the pool, if any, kept
        if not auto_reset:
            return stepped, transition, info
        return self.auto_reset(done, stepped, state.key), transition, info

    def auto_reset(self, done: jax.Array, stepped: EnvState, keys: jax.Array) -> EnvState:
        """``stepped`` with its ``done`` envs replaced by fresh episodes from ``keys``.

        A ``cond`` on whether any env is done, so that the steps where none is skip the reset's
        work (on a GPU the host reads the predicate: ``benchmarks/bench_train.py --parts conds``
        times this against resetting on every step). With a start pool the new episode starts
        from one of the env's pooled initial states, picked uniformly (``restart``), and the
        task's reset is not part of the program at all.
        """
        def fresh():
            if not isinstance(stepped, PooledEnvState):
                return select_envs(done, self.reset(keys), stepped)
            episodes = EnvState(stepped.sim, stepped.time, stepped.episode_return, stepped.key)
            new = select_envs(done, self.restart(stepped), episodes)  # the pool itself is never selected over
            return PooledEnvState(new.sim, new.time, new.episode_return, new.key, stepped.starts)

        return jax.lax.cond(jnp.any(done), fresh, lambda: stepped)

    def restart(self, state: PooledEnvState) -> EnvState:
        """New episodes from the start pool: each env's ``sim`` one of its ``starts``, picked
        uniformly with its carried key; time and return zero. Returned without the pool."""
        batch_ndim = state.time.ndim

        def one(starts, key):
            k_pick, k_carry = jax.random.split(key)
            i = jax.random.randint(k_pick, (), 0, self.start_pool)
            return EnvState(jax.tree.map(lambda x: x[i], starts), jnp.zeros((), jnp.int32),
                            jnp.zeros((), jnp.float32), k_carry)

        return _vmap_n(one, batch_ndim)(state.starts, state.key)
