"""TD3 (Fujimoto et al. 2018): DDPG with clipped double Q, target policy smoothing and a delayed actor.

docs/algorithm.md#baselines: twin critics (``TwinCritic``), target y = r + γ(1 − terminal)·min(Q'1, Q'2)(s', ã') at
ã' = clip(μ'(s') + clip(N(0, ``target_noise``²), −c, c), −1, 1), c = ``target_noise_clip``; the
actor (on Q1) and all targets update only when ``steps % policy_delay == 0`` (the first
iteration updates), the critics every iteration. ``actor_loss`` is reported every iteration:
the loss computed this iteration, also where its step is discarded. The update is the
deterministic family's in ``apaa_jax.agents.ddpg`` with all three changes on.
"""

from __future__ import annotations

import jax

from apaa_jax.agent_config import AgentConfig
from apaa_jax.agents import ddpg
from apaa_jax.agents.common import AgentState
from apaa_jax.types import Transition

__all__ = ["init", "act", "update", "q_value", "TD3", "CONFIG_DEFAULTS"]

TD3 = ddpg.DeterministicVariant(twin=True, smooth_target=True, delay=True)
CONFIG_DEFAULTS = ddpg.CONFIG_DEFAULTS  # Fujimoto et al.'s target actor, τ = 0.005, moved every policy_delay-th iteration

act = ddpg.act


def init(key: jax.Array, obs_size: int, action_size: int, config: AgentConfig) -> AgentState:
    """TD3: twin critics, a deterministic actor."""
    return ddpg.family_init(TD3, key, obs_size, action_size, config)


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One TD3 iteration: smoothed clipped double-Q target, critic step, delayed actor and target step."""
    return ddpg.family_update(TD3, state, batch, key)


def q_value(state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """min(Q1, Q2)(s, a) of the online critics, the value TD3 bootstraps from."""
    return ddpg.family_q_value(TD3, state, obs, action)
