"""The learners and their registry: ``algo=NAME`` trains the ``Agent`` registered as NAME.

Each line below registers one algorithm (``apaa_jax.agents.base.Algorithm``): its agent, its config
class (the agent keys it reads, with its defaults) and its label and colour in the figures. A variant
of a family is its family's update with options, not a module, and its config a subclass of the
family's: TD3 is DDPG's (``ddpg.TD3``, ``ddpg.Td3Config``), SAC-t and BRAC are SAC's (``sac.SAC_T``,
``sac.BRAC``; ``sac.SacTConfig``, ``sac.BracConfig``). The training loop looks an algorithm up here by name
and never asks which one it runs; ``register`` adds one from outside the package
(docs/architecture.md#adding-an-algorithm). ``ALGORITHMS`` is the registered names, read at each
access.
"""

from __future__ import annotations

from apaa_jax.agents import apaa, ddpg, sac
from apaa_jax.agents.base import Agent, Algorithm, algorithm, names, register, unregister
from apaa_jax.agents.common import AgentState

__all__ = ["ALGORITHMS", "Agent", "Algorithm", "AgentState", "register", "unregister", "algorithm", "names",
           "get_agent"]

# APAA in the strongest colour.
register(Algorithm("apaa", apaa, config=apaa.ApaaConfig, label="APAA", color="#d62728"))
register(Algorithm("ddpg", ddpg, config=ddpg.DdpgConfig, label="DDPG", color="#9467bd"))
register(Algorithm("td3", ddpg.TD3, config=ddpg.Td3Config, label="TD3", color="#2ca02c"))
register(Algorithm("sac", sac, config=sac.SacConfig, label="SAC", color="#17becf"))
register(Algorithm("sac_t", sac.SAC_T, config=sac.SacTConfig, label="SAC-t", color="#1f77b4"))
register(Algorithm("brac", sac.BRAC, config=sac.BracConfig, label="BRAC", color="#ff7f0e"))


def __getattr__(name: str):
    if name == "ALGORITHMS":  # the names registered now, also after a ``register`` from outside
        return names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def get_agent(name: str) -> Agent:
    """The ``Agent`` registered as ``name`` (``init``, ``act``, ``update``, ``q_value``)."""
    return algorithm(name).agent
