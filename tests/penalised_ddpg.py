"""A toy algorithm added from outside the package (docs/architecture.md#adding-an-algorithm).

DDPG whose actor loss adds c·mean‖μ(s)‖², c = ``agent.action_penalty``: the actor pays for large
actions. It is an ``apaa_jax.agents.Agent`` (the four functions below), built from the package's
public pieces, with its config (``PenaltyConfig``: the learner keys and one key of its own) and one
metric of its own (``action_penalty``, the batch mean ‖μ(s)‖²). tests/test_registry.py registers it:

    register(Algorithm("penalised_ddpg", penalised_ddpg, config=PenaltyConfig, label="DDPG + penalty"))
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from apaa_jax.core import losses
from apaa_jax.agents.agent_config import LearnerConfig, field
from apaa_jax.agents.common import (AgentState, advance, apply_adam, critic_network, explore, init_state,
                                    target_actor)
from apaa_jax.core.networks import DeterministicPolicy, compute_dtype
from apaa_jax.core.types import Transition


@dataclasses.dataclass(frozen=True)
class PenaltyConfig(LearnerConfig):
    """What the toy reads: what every learner built on agents.common reads, and its own key."""

    action_penalty: float = field(0.1, "c, weight of the action penalty c·mean‖μ(s)‖² in the actor loss", low=0.0)


def _nets(config: PenaltyConfig, action_size: int):
    policy = DeterministicPolicy(config.hidden_sizes, action_size, compute_dtype(config.compute_dtype))
    return policy, critic_network(config, twin=False)


def init(key: jax.Array, obs_size: int, action_size: int, config: PenaltyConfig) -> AgentState:
    """Fresh actor and critic, targets equal to them, Adam states, 0 iterations done."""
    return init_state(*_nets(config, action_size), key, obs_size, action_size, config)


def act(state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    """μ(s) if ``deterministic``, else clip(μ(s) + N(0, exploration_noise_std²), −1, 1)."""
    action = _nets(state.config, state.action_size)[0].apply(state.actor_params, obs)
    return action if deterministic else explore(action, key, state.config.exploration_noise_std)


def q_value(state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Q(s, a) of the online critic."""
    return _nets(state.config, state.action_size)[1].apply(state.critic_params, obs, action)


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """DDPG's iteration (critic step on y = r + γ(1 − terminal)·Q'(s', μ'(s')), actor step, targets)
    with the action penalty in the actor loss."""
    cfg = state.config
    policy, critic = _nets(cfg, state.action_size)
    q_next = critic.apply(state.target_critic_params, batch.next_obs, policy.apply(target_actor(state), batch.next_obs))
    target = losses.ddpg_target(batch.reward, batch.bootstrap_discount(cfg.discount), q_next)

    def critic_loss_fn(params):
        q = critic.apply(params, batch.obs, batch.action)
        return losses.td_critic_loss(q, target), q

    critic_params, critic_opt_state, critic_loss, q = apply_adam(
        cfg.critic_lr, critic_loss_fn, state.critic_params, state.critic_opt_state)

    def actor_loss_fn(params):
        action = policy.apply(params, batch.obs)
        penalty = jnp.mean(jnp.sum(action ** 2, axis=-1))
        q_pi = critic.apply(critic_params, batch.obs, action)  # the critic just updated
        return losses.deterministic_actor_loss(q_pi) + cfg.action_penalty * penalty, penalty

    actor_params, actor_opt_state, actor_loss, penalty = apply_adam(
        cfg.actor_lr, actor_loss_fn, state.actor_params, state.actor_opt_state)
    new_state = advance(state, cfg, actor_params=actor_params, critic_params=critic_params,
                        actor_opt_state=actor_opt_state, critic_opt_state=critic_opt_state)
    return new_state, dict(critic_loss=critic_loss, actor_loss=actor_loss, q=jnp.mean(q), action_penalty=penalty)
