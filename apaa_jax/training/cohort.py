"""Several runs of one task stepped as one env batch: a grid's cells of an env in one program.

At the paper protocol's 1 env per seed the MJX step, not the update, is most of an iteration,
and the step is latency-bound: a few times more envs cost little more (BENCHMARKS.md). The cells of one env in the
comparison grid differ only in the learner, so a ``Cohort`` steps all their envs together:
each iteration, every member acts for its own envs (its ``trainer.act_fn``), the envs of all members
take one vectorised step, and every member stores its transitions and learns (``trainer.store``,
its ``trainer.advance_fn``). A member's run is the same as alone — same keys, same envs, same updates —
only the envs of the others ride in the same step (``tests/test_cohort.py`` checks the states
are equal, on pendulum). On the MJX tasks "the same" holds to float rounding only: MJX's step
is not bitwise the same at another batch size (ant on a CPU: next observations 7e-7 apart after
one step of 8 envs alone and as half of 16), and a chaotic task grows that to a different run
(2.8 apart after 40 steps), so a member's curve depends on the cohort's size like a reseed.

Members must agree on what the shared step and epoch are made of (``SHARED_KEYS``); their
learners, seeds and update settings may differ. One device: the members' states are not
sharded over a mesh. ``alone(trainer)`` is one run as a cohort of one, trained by its own
(sharded) programs: the loop trains both through the same ``Cohort`` fields.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp

from apaa_jax.training.compile_ahead import CompileAhead
from apaa_jax.config import TrainConfig
from apaa_jax.envs import make_env
from apaa_jax.core.errors import ConfigError
from apaa_jax.core.private_apis import jit_cache_size
from apaa_jax.training.trainer import (Trainer, TrainerState, act_fn, advance_fn, build_trainer, epoch_fn, init_fn, jit_epoch,
                              store, summarise)

__all__ = ["Cohort", "SHARED_KEYS", "build_cohort", "alone"]

# What the one env step and the one scanned epoch of all members are made of.
SHARED_KEYS = ("env", "episode_length", "ls_iterations", "start_pool", "physics", "num_envs", "eval_every", "total_steps")


def _check_shared(cfgs: Sequence[TrainConfig]) -> None:
    if not cfgs:
        raise ConfigError("cohort: needs at least one config")
    for key in SHARED_KEYS:
        values = [getattr(c, key) for c in cfgs]
        if len(set(values)) > 1:
            raise ConfigError(f"{key}: the runs of a cohort must share it (they step one env batch); got {values}")
    for c in cfgs:
        if len(c.devices) > 1 or (not c.devices and jax.local_device_count() > 1):
            raise ConfigError(f"devices: a cohort runs on one device; set devices=<one id> (got {list(c.devices)})")


@dataclasses.dataclass(frozen=True, eq=False)
class Cohort:
    """Runs trained by one epoch program; nothing changes after it is built.

    ``members`` are the runs' own ``Trainer``s (for evaluation, checkpoints and the policy);
    ``init()`` returns the tuple of their fresh ``TrainerState``s, and ``run_epoch`` takes and
    returns that tuple with the tuple of their epoch summaries, each exactly what the member's
    own ``run_epoch`` would return. ``programs`` names the jitted programs behind ``init`` and
    ``run_epoch`` with their abstract arguments, for ``compile_ahead``.
    """

    members: tuple[Trainer, ...]
    init: Callable[[], tuple[TrainerState, ...]]
    run_epoch: Callable
    programs: Mapping[str, tuple[Any, tuple]]

    @property
    def trace_counts(self) -> dict[str, int]:
        """The programs jax holds for ``run_epoch`` (as ``Trainer.trace_counts``)."""
        return {"run_epoch": jit_cache_size(self.programs["run_epoch"][0])}

    def compile_ahead(self, ahead: CompileAhead, *names: str, prefix: str = "") -> None:
        """Start compiling ``names`` (of ``init`` and ``run_epoch``; each member's evaluation is its
        own ``Trainer.compile_ahead``) on ``ahead``, as ``Trainer.compile_ahead`` does."""
        for name in names:
            jitted, args = self.programs[name]
            ahead.submit(prefix + name, jitted, *args)


def alone(trainer: Trainer) -> Cohort:
    """``trainer``'s run as a cohort of one, trained by its own programs (sharded over its mesh)."""
    def run_epoch(states: tuple[TrainerState]):
        state, summary = trainer.run_epoch(states[0])
        return (state,), (summary,)

    return Cohort(members=(trainer,), init=lambda: (trainer.init(),), run_epoch=run_epoch,
                  programs={"init": (trainer.init, ()), "run_epoch": (trainer.run_epoch, (trainer.abstract_state,))})


def build_cohort(cfgs: Sequence[TrainConfig]) -> Cohort:
    """The runs of ``cfgs`` (one task: ``SHARED_KEYS``) stepped as one env batch, on one device.

    Each iteration every member acts (``act_fn``), all members' envs take one ``env.step``, and
    each member stores its slice of the step (``store``) and learns (``advance_fn``); the epoch is
    ``epoch_fn`` of that iteration, summarising each member as its own epoch would."""
    cfgs = list(cfgs)
    _check_shared(cfgs)
    env = make_env(cfgs[0].env, cfgs[0].episode_length, cfgs[0].ls_iterations, cfgs[0].start_pool, cfgs[0].physics)
    members = tuple(build_trainer(cfg, env=env) for cfg in cfgs)
    acts = [act_fn(m.cfg, env, m.agent) for m in members]
    advances = [advance_fn(m.cfg, m.agent) for m in members]
    inits = [init_fn(m.cfg, env, m.agent, m.mesh) for m in members]

    def iteration(states: tuple[TrainerState, ...], _):
        acted = [act(s) for act, s in zip(acts, states)]
        sizes = [a.shape[0] for _, a, _ in acted]
        env_state = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *[s.env for s in states])
        action = jnp.concatenate([a for _, a, _ in acted], axis=0)
        stepped = env.step(env_state, action)
        bounds = [sum(sizes[:i]) for i in range(len(sizes) + 1)]
        new_states, outs = [], []
        for i, (advance, state, (agents, _, keys)) in enumerate(zip(advances, states, acted)):
            env_state, transition, info = jax.tree.map(lambda x: x[bounds[i]:bounds[i + 1]], stepped)
            new_state, out = advance(store(state, transition), agents, env_state, info, keys)
            new_states.append(new_state)
            outs.append(out)
        return tuple(new_states), tuple(outs)

    def init_all() -> tuple[TrainerState, ...]:
        """Every member's fresh state."""
        return tuple(fresh() for fresh in inits)

    shardings = tuple(m.state_sharding for m in members)  # as each member's own programs place them
    init = jax.jit(init_all, out_shardings=shardings)
    epoch = epoch_fn(iteration, cfgs[0].iterations_per_epoch, lambda states, outs: tuple(map(summarise, states, outs)))
    run_epoch = jit_epoch(epoch, shardings, members[0].mesh)
    return Cohort(members=members, init=init, run_epoch=run_epoch,
                  programs={"init": (init, ()), "run_epoch": (run_epoch, (tuple(m.abstract_state for m in members),))})
