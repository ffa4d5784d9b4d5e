"""The learners, each one module with ``init``, ``act``, ``update`` and ``q_value``.

The training loop looks an algorithm up here by name and never asks which one it runs.
"""

from __future__ import annotations

import types

from apaa_jax.agents import apaa
from apaa_jax.agents.common import AgentState

__all__ = ["ALGORITHMS", "get_agent", "AgentState"]

_REGISTRY: dict[str, types.ModuleType] = {
    "apaa": apaa,
}
ALGORITHMS = tuple(_REGISTRY)


def get_agent(name: str) -> types.ModuleType:
    """The algorithm module registered as ``name`` (``init``, ``act``, ``update``, ``q_value``)."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"algo: unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}") from None
