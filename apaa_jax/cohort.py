"""Several runs of one task stepped as one env batch: a grid's cells of an env in one program.

At the paper protocol's 1 env per seed the MJX step, not the update, is most of an iteration,
and the step is latency-bound: a few times more envs cost little more (BENCHMARKS.md). The cells of one env in the
comparison grid differ only in the learner, so a ``Cohort`` steps all their envs together:
each iteration, every member acts for its own envs (``Trainer.act``), the envs of all members
take one vectorised step, and every member stores its transitions and learns
(``Trainer.absorb``). A member's run is the same as alone — same keys, same envs, same updates —
only the envs of the others ride in the same step (``tests/test_cohort.py`` checks the states
are equal, on pendulum). On the MJX tasks "the same" holds to float rounding only: MJX's step
is not bitwise the same at another batch size (ant on a CPU: next observations 7e-7 apart after
one step of 8 envs alone and as half of 16), and a chaotic task grows that to a different run
(2.8 apart after 40 steps), so a member's curve depends on the cohort's size like a reseed.

Members must agree on what the shared step and epoch are made of (``SHARED_KEYS``); their
learners, seeds and update settings may differ. One device: the members' states are not
sharded over a mesh.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from apaa_jax import sharding
from apaa_jax.compile_ahead import CompileAhead
from apaa_jax.config import TrainConfig
from apaa_jax.envs import make_env
from apaa_jax.errors import ConfigError
from apaa_jax.trainer import Trainer, TrainerState

__all__ = ["Cohort", "SHARED_KEYS"]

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


class Cohort:
    """The jitted ``init`` and ``run_epoch`` of several ``Trainer``s sharing one env batch.

    ``members`` are the runs' own ``Trainer``s (for evaluation, checkpoints and the policy);
    ``run_epoch`` takes and returns the tuple of their ``TrainerState``s, and returns the tuple
    of their epoch summaries, each exactly what the member's own ``run_epoch`` would return.
    """

    def __init__(self, cfgs: Sequence[TrainConfig]):
        cfgs = list(cfgs)
        _check_shared(cfgs)
        self.env = make_env(cfgs[0].env, cfgs[0].episode_length, cfgs[0].ls_iterations, cfgs[0].start_pool, cfgs[0].physics)
        self.members = [Trainer(cfg, env=self.env) for cfg in cfgs]
        self.iterations = cfgs[0].iterations_per_epoch
        shardings = tuple(m.state_sharding for m in self.members)  # as each member's own programs place them
        self.init = jax.jit(self._init_all, out_shardings=shardings)
        self.run_epoch = jax.jit(self._run_epoch, donate_argnums=0, in_shardings=(shardings,),
                                 out_shardings=(shardings, sharding.replicated(self.members[0].mesh)))

    @property
    def trace_counts(self) -> dict[str, int]:
        """The programs jax holds for ``run_epoch`` (as ``Trainer.trace_counts``)."""
        return {"run_epoch": self.run_epoch._cache_size()}

    def compile_ahead(self, ahead: CompileAhead, *programs: str, prefix: str = "") -> None:
        """Start compiling ``programs`` (of ``init`` and ``run_epoch``; each member's evaluation
        is its own ``Trainer.compile_ahead``) on ``ahead``, as ``Trainer.compile_ahead`` does."""
        args = {"init": (), "run_epoch": (tuple(m.abstract_state for m in self.members),)}
        for name in programs:
            ahead.submit(prefix + name, getattr(self, name), *args[name])

    def _init_all(self) -> tuple[TrainerState, ...]:
        """Every member's fresh state (``init``, jitted)."""
        return tuple(m._init() for m in self.members)

    def _iteration(self, states: tuple[TrainerState, ...], _):
        acted = [m.act(s) for m, s in zip(self.members, states)]
        sizes = [a.shape[0] for _, a, _ in acted]
        env_state = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *[s.env for s in states])
        action = jnp.concatenate([a for _, a, _ in acted], axis=0)
        env_state, transition, info = self.env.step(env_state, action)
        stepped = (env_state, transition, info)
        bounds = [sum(sizes[:i]) for i in range(len(sizes) + 1)]
        new_states, outs = [], []
        for i, (member, state, (agent, _, keys)) in enumerate(zip(self.members, states, acted)):
            part = jax.tree.map(lambda x: x[bounds[i]:bounds[i + 1]], stepped)
            new_state, out = member.absorb(state, agent, *part, keys)
            new_states.append(new_state)
            outs.append(out)
        return tuple(new_states), tuple(outs)

    def _run_epoch(self, states: tuple[TrainerState, ...]):
        states, outs = jax.lax.scan(self._iteration, tuple(states), None, length=self.iterations)
        return states, tuple(m.summarise(s, o) for m, s, o in zip(self.members, states, outs))
