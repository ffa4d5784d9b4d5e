"""The algorithm interface: the ``Agent`` protocol every learner provides, and the registry of algorithms.

An algorithm is an ``Agent`` (four functions the training loop traces under ``jit`` and ``vmap``)
and its registration, an ``Algorithm``: its name, its config class (whose fields are the agent
keys it reads, with its defaults), and how the figures show it. ``register(Algorithm(...))`` is
the one line that makes ``python -m apaa_jax.train algo=NAME`` train it; ``unregister(NAME)``
takes it back.
docs/architecture.md#adding-an-algorithm works one example through.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import jax

from apaa_jax.agents.agent_config import LearnerConfig
from apaa_jax.core.registry import Registry
from apaa_jax.core.types import Transition

__all__ = ["Agent", "Algorithm", "register", "unregister", "algorithm", "names"]

Metrics = dict[str, jax.Array]


@runtime_checkable
class Agent(Protocol):
    """What the loop calls of a learner, for one seed (the loop vmaps every call over seeds).

    The state is an ``apaa_jax.agents.common.AgentState`` (or any pytree carrying ``config``,
    ``steps`` and ``obs_stats`` as it does); observations reach ``act``, ``update`` and ``q_value``
    as the learner sees them (``apaa_jax.agents.common.observe``). A module whose top level defines
    these four functions is an ``Agent``, as is an object with them as methods.

    A learner with a soft value (an entropy term in its target) may also define
    ``entropy_bonus(state, obs, key) -> [N]``: the term its soft value adds at each state,
    −w(s)·log π(ã|s) with ã ~ π(·|s) and w its entropy weight. The evaluation's soft value bias
    reads it (docs/algorithm.md#value-bias); without it the soft bias is the hard one.

    Two more optional functions serve the buffer-state value bias (``buffer_bias=true``):
    ``sample_action(state, obs, key) -> [N, A]``, an action ã ~ π(·|s) of a stochastic policy without
    exploration noise, the policy its target bootstraps on (the bias then also rolls out with it;
    with the key of ``entropy_bonus`` it draws the same ã); and ``critic_q_values(state, obs, action)
    -> tuple of [N]``, each critic's own Q(s, a) (Q1, Q2 for twins), which the bias logs beside
    ``q_value`` where there are two.
    """

    def init(self, key: jax.Array, obs_size: int, action_size: int, config: LearnerConfig) -> Any:
        """A fresh state: parameters, targets, optimiser states, 0 iterations done; ``config`` an
        instance of the algorithm's registered config class."""

    def act(self, state: Any, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
        """Actions in [-1, 1] for ``obs`` [N, obs_size]: the collecting policy, or the evaluated one if
        ``deterministic``."""

    def update(self, state: Any, batch: Transition, key: jax.Array) -> tuple[Any, Metrics]:
        """One gradient iteration on a batch [B]; the metrics are scalars, the same keys on every call
        (the loop logs each one, as a mean over seeds and per seed)."""

    def q_value(self, state: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The value estimate Q(s, a) [N] the algorithm bootstraps from (the value bias is measured on it)."""


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """One registered algorithm: ``algo=name`` trains ``agent`` with a ``config``.

    - ``config``: the algorithm's agent config class, a frozen dataclass subclassing
      ``LearnerConfig`` (``apaa_jax.agents.agent_config``). Its fields are the agent keys (``agent.X``)
      the learner reads, with the algorithm's own defaults (the class itself decorated
      ``@dataclasses.dataclass(frozen=True)``, else its annotations would be no fields): the run's config holds an instance as
      its ``agent`` section, ``--help algo=NAME`` lists the fields, config.yaml saves them; a
      preset's or a shared setting's value of a key the class lacks is not taken, and a key=value
      override of one is refused.
    - ``label`` and ``color``: its name and line colour in the figures (``apaa_jax.analysis.plots``); no colour
      = the next of a fallback cycle.
    """

    name: str
    agent: Agent
    config: type[LearnerConfig]
    label: str = ""
    color: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "label", self.label or self.name)
        missing = [fn for fn in ("init", "act", "update", "q_value") if not callable(getattr(self.agent, fn, None))]
        if missing:
            raise TypeError(f"algorithm {self.name!r}: its agent lacks {', '.join(missing)} (see apaa_jax.agents.base.Agent)")
        if not (isinstance(self.config, type) and issubclass(self.config, LearnerConfig)
                and "__dataclass_params__" in vars(self.config) and self.config.__dataclass_params__.frozen):
            raise TypeError(f"algorithm {self.name!r}: config must be a frozen dataclass subclassing LearnerConfig; "
                            f"got {self.config!r}")

    @property
    def keys(self) -> tuple[str, ...]:
        """The agent keys the algorithm reads: its config's fields, in their order."""
        return tuple(f.name for f in dataclasses.fields(self.config))


_REGISTRY: Registry[Algorithm] = Registry("algo", "algorithm", "unregister")


def register(spec: Algorithm) -> Algorithm:
    """Make ``algo=spec.name`` train ``spec.agent``; ValueError if the name is taken."""
    return _REGISTRY.add(spec.name, spec)


def unregister(name: str) -> Algorithm:
    """Take algorithm ``name`` out of the registry; returns its registration."""
    return _REGISTRY.remove(name)


def names() -> tuple[str, ...]:
    """The registered algorithms' names, in the order they were registered."""
    return _REGISTRY.names()


def algorithm(name: str) -> Algorithm:
    """The registration of ``name``; ValueError naming the registered ones if there is none."""
    return _REGISTRY.get(name)
