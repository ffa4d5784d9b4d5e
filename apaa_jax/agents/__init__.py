"""The learners, each one module with ``init``, ``act``, ``update`` and ``q_value``.

A learner with a soft value (an entropy term in its target) also has ``entropy_bonus(state, obs, key)``:
the term its soft value adds at each state, −w(s)·log π(ã|s) with ã ~ π(·|s) and w its entropy weight;
the evaluation's soft value bias reads it (docs/algorithm.md#value-bias), zero for a learner without one.

The training loop looks an algorithm up here by name and never asks which one it runs. A module
may also hold ``CONFIG_DEFAULTS``, a nested mapping of config keys: the algorithm's own values,
applied over the bare field values and under any preset (``apaa_jax.config.build_config``), e.g.
DDPG's and TD3's target actor.
"""

from __future__ import annotations

import types

from apaa_jax.agents import apaa, brac, ddpg, sac, sac_t, td3
from apaa_jax.agents.common import AgentState

__all__ = ["ALGORITHMS", "get_agent", "algorithm_defaults", "AgentState"]

_REGISTRY: dict[str, types.ModuleType] = {
    "apaa": apaa,
    "ddpg": ddpg,
    "td3": td3,
    "sac": sac,
    "sac_t": sac_t,
    "brac": brac,
}
ALGORITHMS = tuple(_REGISTRY)


def get_agent(name: str) -> types.ModuleType:
    """The algorithm module registered as ``name`` (``init``, ``act``, ``update``, ``q_value``)."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"algo: unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}") from None


def algorithm_defaults(name: str) -> dict:
    """The config values algorithm ``name`` sets for itself (its module's ``CONFIG_DEFAULTS``; {} for none)."""
    return dict(getattr(get_agent(name), "CONFIG_DEFAULTS", {}))
