"""The training loop's variants the benchmarks time beside it (``benchmarks/bench_train.py``'s ``conds`` and
``overlap`` parts), composed from the trainer's builders (``act_fn``, ``store``, ``learn_fn``,
``skipped_metrics_fn``, ``end_iteration``, ``epoch_fn``, ``jit_epoch``) as the trainer composes its own
epoch, and what a compiled program is counted by (``kernel_count``).

* ``select_instead_of_conds``: the epoch with its two ``lax.cond``s (an env's auto-reset, learning once
  warm-up is over) computed both ways and selected: the same results, other costs;
* ``overlap_collection``: the same with each step's env step and updates independent (replay one step
  behind), optionally on a second GPU stream.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Callable

import jax
import jax.numpy as jnp

from apaa_jax.agents.common import tree_select
from apaa_jax.core import replay
from apaa_jax.envs import select_envs
from apaa_jax.training.trainer import (Trainer, act_fn, end_iteration, epoch_fn, jit_epoch, learn_fn,
                                       skipped_metrics_fn, store, summarise, warmup_over)

__all__ = ["Loop", "advance_by_select", "step_resetting_by_select", "select_instead_of_conds", "overlap_collection",
           "kernel_count"]


@dataclasses.dataclass(frozen=True)
class Loop:
    """A jitted epoch program and the jitted init it starts from: a ``Trainer``'s own, or one of the
    variants here."""

    init: Callable
    run_epoch: Callable


def advance_by_select(cfg, agent) -> Callable:
    """``trainer.advance_fn`` with its ``lax.cond`` on whether warm-up is over replaced by computing both
    branches and selecting: the updates run on every step and are kept once warm-up is over."""
    learn, skipped_metrics = learn_fn(cfg, agent), skipped_metrics_fn(cfg, agent)

    def advance(state, agents, env_state, info, keys):
        k_next, k_update = keys
        agents, metrics = tree_select(warmup_over(cfg, state), learn(agents, state.buffer, k_update),
                                      (agents, skipped_metrics(state)))
        return end_iteration(cfg, state, agents, metrics, env_state, info, k_next)

    return advance


def step_resetting_by_select(env, env_state, action):
    """``env.step`` whose auto-reset resets every env on every step and keeps the reset where an env is
    done (``select_envs``), where ``VectorEnv.auto_reset`` is a cond on whether any is."""
    stepped, transition, info = env.step(env_state, action, auto_reset=False)
    return select_envs(info.terminal | info.truncated, env.reset(env_state.key), stepped), transition, info


def _jit_epoch(trainer: Trainer, epoch: Callable) -> Loop:
    """``epoch`` jitted as ``trainer``'s own epoch is (``jit_epoch``), beside ``trainer``'s init."""
    return Loop(trainer.init, jit_epoch(epoch, trainer.state_sharding, trainer.mesh))


def select_instead_of_conds(trainer: Trainer) -> Loop:
    """``trainer``'s epoch with its two conds computed both ways and selected (``bench_train.py``'s
    ``conds`` part): every step resets all envs and keeps the reset where an env is done, and learns
    and keeps the update once warm-up is over. The same results, other costs."""
    cfg, env = trainer.cfg, trainer.env
    act, advance = act_fn(cfg, env, trainer.agent), advance_by_select(cfg, trainer.agent)

    def iteration(state, _):  # ``trainer.iteration_fn``'s, with these selects
        agents, action, keys = act(state)
        env_state, transition, info = step_resetting_by_select(env, state.env, action)
        return advance(store(state, transition), agents, env_state, info, keys)

    return _jit_epoch(trainer, epoch_fn(iteration, cfg.iterations_per_epoch))


def overlap_collection(trainer: Trainer, on_stream: bool = True) -> Loop:
    """``trainer``'s epoch (selects for its conds, as ``select_instead_of_conds``) with the env step and the
    updates of an iteration independent, so that nothing orders them: each step's transitions are
    stored at the start of the next step (the epoch's first step, which has none pending, runs
    before the scan of the others, and the epoch's last are stored after it), so the updates of
    step t draw from the transitions of the steps before t (replay one step behind) while step t's
    env step runs. The reservoir (``buffer_bias``) is not fed. With
    ``on_stream`` the env step is a call on a second GPU stream (``jax.experimental.compute_on``),
    which is what lets XLA run the two at once; a CPU ignores the annotation. Storing a step late
    rather than learning before storing keeps the buffer's writes in place (learning from the
    buffer that the same step then writes makes XLA copy it)."""
    from jax.experimental import compute_on as streams

    cfg = trainer.cfg
    act, advance = act_fn(cfg, trainer.env, trainer.agent), advance_by_select(cfg, trainer.agent)
    step = jax.jit(lambda env_state, action: step_resetting_by_select(trainer.env, env_state, action))
    if on_stream:
        on = getattr(streams, "compute_on2", streams.compute_on)  # jax >= 0.11: the function form took the name
        step = on(step, compute_type="gpu_stream:1", out_memory_spaces=jax.memory.Space.Device)
    add = jax.vmap(replay.add)

    def learn_before_storing(state):
        """One step whose transitions are returned, not stored, with its outputs."""
        agent, action, keys = act(state)
        env_state, transition, info = step(state.env, action)
        state, out = advance(state, agent, env_state, info, keys)
        return state, transition, out

    def iteration(carry, _):
        state, pending = carry
        state, transition, out = learn_before_storing(state.replace(buffer=add(state.buffer, pending)))
        return (state, transition), out

    def run_epoch(state):
        state, pending, first = learn_before_storing(state)
        (state, last), out = jax.lax.scan(iteration, (state, pending), None, length=cfg.iterations_per_epoch - 1)
        out = jax.tree.map(lambda x, xs: jnp.concatenate([x[None], xs]), first, out)
        state = state.replace(buffer=add(state.buffer, last))
        return state, summarise(state, out)

    return _jit_epoch(trainer, run_epoch)


_NON_KERNEL_OPS = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "copy-start", "copy-done",
                   "after-all", "partition-id", "replica-id"}


def kernel_count(hlo_text: str) -> int:
    """Instructions of a compiled module's entry computation that launch device work (fusions,
    library calls such as cuBLAS matmuls, loops), i.e. an estimate of the kernels one call runs."""
    entry = hlo_text[hlo_text.index("\nENTRY "):]
    entry = entry[:entry.index("\n}")]
    ops = [re.search(r"\s([a-z][a-z0-9-]*)\(", line.split("=", 1)[1]) for line in entry.splitlines()[1:]
           if "=" in line]
    return sum(1 for op in ops if op and op.group(1) not in _NON_KERNEL_OPS)
