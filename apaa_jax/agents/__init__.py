"""The learners, each one module with ``init``, ``act``, ``update`` and ``q_value``.

The training loop looks an algorithm up here by name and never asks which one it runs.
"""

from __future__ import annotations

import types

from apaa_jax.agents import apaa, brac, ddpg, sac, sac_t, td3
from apaa_jax.agents.common import AgentState

__all__ = ["ALGORITHMS", "get_agent", "AgentState"]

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
