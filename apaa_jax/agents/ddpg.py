"""DDPG (Lillicrap et al. 2015) and the deterministic actor-critic family it heads.

See docs/algorithm.md#baselines. A deterministic actor μ(s) = tanh(MLP(s))
(``DeterministicPolicy``) and Q critics, trained by the deterministic policy gradient
−mean Q(s, μ(s)). One ``update`` is one iteration in the order of Algorithm 1
(docs/algorithm.md#one-iteration-and-the-loop): critic step, actor step (on the critics just
updated), target update.

``DeterministicVariant`` names the three things TD3 (Fujimoto et al. 2018) adds; a variant is
an ``Agent`` (``apaa_jax.agents.base``), and ``TD3``, this module's update with all three on, is
registered as ``td3`` (``apaa_jax.agents``) with ``Td3Config``, DDPG's config (``DdpgConfig``) and
TD3's three keys:

- ``twin``: two critics (``TwinCritic``), the min of the target twins in the target
  (clipped double Q); the actor follows Q1. Off: one ``Critic``.
- ``smooth_target``: the target action is clip(μ'(s') + clip(ε, −c, c), −1, 1),
  ε ~ N(0, ``target_noise``²), c = ``target_noise_clip``.
- ``delay``: the actor step and every target update happen only on iterations with
  ``steps % policy_delay == 0`` (the first iteration updates); the critics step on every
  iteration. The skipped steps are computed and discarded (``tree_select``), which keeps
  the update free of Python branches under ``jit`` and ``vmap``. ``actor_loss`` is the
  loss computed this iteration, also on iterations whose actor step is discarded.

Collection acts with clip(μ(s) + N(0, ``exploration_noise_std``²), −1, 1) (docs/algorithm.md#the-policy-head);
evaluation with μ(s). ``q`` and ``q_value`` are Q for one critic, min(Q1, Q2) for twins (the
value the algorithm bootstraps from).

With ``agent.critic=c51`` each critic is a categorical distribution and Q its mean; the target is the
projected distribution r + γ(1 − terminal)·z of the target critic (for twins, the one of smaller mean),
the loss the cross entropy against it (docs/algorithm.md#the-distributional-critic).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from apaa_jax.core import losses
from apaa_jax.agents.agent_config import CriticHeadConfig, field, field_with_default
from apaa_jax.agents.common import (AgentState, advance, apply_adam, critic_atoms,
                                    critic_metrics, critic_network, critic_regression, critic_target, critic_values,
                                    distributional, explore, init_state, target_actor, tree_select)
from apaa_jax.core.networks import DeterministicPolicy, compute_dtype
from apaa_jax.core.types import Transition

__all__ = ["init", "act", "update", "q_value", "critic_q_values", "DeterministicVariant", "DDPG", "TD3", "DdpgConfig",
           "Td3Config", "family_init", "family_update", "family_q_value", "family_critic_q_values"]


@dataclasses.dataclass(frozen=True)
class DdpgConfig(CriticHeadConfig):
    """DDPG's agent keys: the learner's and the critics' head's, with a target actor of its own.

    ``tau_actor`` defaults to the canonical reading (Lillicrap et al.; Fujimoto et al.'s DDPG and TD3): a
    target actor μ' Polyak-averaged at τ = 0.005, as the target critics are. ``agent.tau_actor=1`` is the
    APAA paper's Table 1 reading (τ_a = 1 for all algorithms: no target actor), which the ``paper`` preset
    keeps. TD3's target actor moves every policy_delay-th iteration.
    """

    tau_actor: float = field_with_default(CriticHeadConfig, "tau_actor", 0.005)


@dataclasses.dataclass(frozen=True)
class Td3Config(DdpgConfig):
    """TD3's agent keys: DDPG's, the target smoothing noise and the policy delay."""

    target_noise: float = field(0.2, "TD3 target policy smoothing noise scale", low=0.0)
    target_noise_clip: float = field(0.5, "TD3 clip of the target smoothing noise", low=0.0)
    policy_delay: int = field(2, "TD3 actor and target update delay, in iterations", low=1)


@dataclasses.dataclass(frozen=True)
class DeterministicVariant:
    """Which of TD3's three changes to DDPG are on (see the module docstring); an ``Agent`` with them."""

    twin: bool = False
    smooth_target: bool = False
    delay: bool = False

    def init(self, key: jax.Array, obs_size: int, action_size: int, config: DdpgConfig) -> AgentState:
        return family_init(self, key, obs_size, action_size, config)

    def act(self, state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
        return act(state, obs, key, deterministic)

    def update(self, state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
        return family_update(self, state, batch, key)

    def q_value(self, state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
        return family_q_value(self, state, obs, action)

    def critic_q_values(self, state: AgentState, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, ...]:
        return family_critic_q_values(self, state, obs, action)


DDPG = DeterministicVariant()
TD3 = DeterministicVariant(twin=True, smooth_target=True, delay=True)


def _policy(config: DdpgConfig, action_size: int) -> DeterministicPolicy:
    return DeterministicPolicy(config.hidden_sizes, action_size, compute_dtype(config.compute_dtype))


def _nets(variant: DeterministicVariant, config: DdpgConfig, action_size: int) -> tuple[nn.Module, nn.Module]:
    return _policy(config, action_size), critic_network(config, variant.twin, critic_atoms(config))


def _critic_outputs(variant: DeterministicVariant, critic: nn.Module, params, obs, action) -> tuple[jax.Array, ...]:
    """Every critic's output at (s, a) as a tuple, (Q,) or (Q1, Q2); logits with ``critic=c51``."""
    q = critic.apply(params, obs, action)
    return tuple(q) if variant.twin else (q,)


def _value(qs: tuple[jax.Array, ...]) -> jax.Array:
    """The value estimate: Q, or min(Q1, Q2) for twins."""
    return jnp.minimum(*qs) if len(qs) == 2 else qs[0]


def family_init(variant: DeterministicVariant, key: jax.Array, obs_size: int, action_size: int,
                config: DdpgConfig) -> AgentState:
    """Fresh actor and critic(s), targets equal to the online networks, Adam states, 0 iterations done."""
    actor, critic = _nets(variant, config, action_size)
    return init_state(actor, critic, key, obs_size, action_size, config)


def act(state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    """μ(s) if ``deterministic``, else clip(μ(s) + ε_x, −1, 1), ε_x ~ N(0, exploration_noise_std²)."""
    action = _policy(state.config, state.action_size).apply(state.actor_params, obs)
    if deterministic:
        return action
    return explore(action, key, state.config.exploration_noise_std)


def family_critic_q_values(variant: DeterministicVariant, state: AgentState, obs: jax.Array,
                           action: jax.Array) -> tuple[jax.Array, ...]:
    """Each online critic's own Q(s, a) [N]: (Q,), or (Q1, Q2) for twins (with c51 each distribution's mean)."""
    _, critic = _nets(variant, state.config, state.action_size)
    return critic_values(state.config, _critic_outputs(variant, critic, state.critic_params, obs, action))


def family_q_value(variant: DeterministicVariant, state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The value estimate Q(s, a) (min(Q1, Q2) for twins) of the online critic(s)."""
    return _value(family_critic_q_values(variant, state, obs, action))


def family_update(variant: DeterministicVariant, state: AgentState, batch: Transition,
                  key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One iteration on a batch [B]: critic step, actor step, target update (each gated as ``variant`` says)."""
    cfg = state.config
    actor, critic = _nets(variant, cfg, state.action_size)

    # Target: y = r + γ(1 − terminal)·Q'(s', ã'), min over twin target critics.
    action_n = actor.apply(target_actor(state), batch.next_obs)
    if variant.smooth_target:
        noise = cfg.target_noise * jax.random.normal(key, action_n.shape, action_n.dtype)
        action_n = losses.td3_target_action(action_n, noise, jnp.float32(cfg.target_noise_clip))
    outputs_n = _critic_outputs(variant, critic, state.target_critic_params, batch.next_obs, action_n)
    discount = batch.bootstrap_discount(cfg.discount)
    if distributional(cfg):  # the projected distribution (of smaller mean, for twins)
        target = critic_target(cfg, batch.reward, discount, outputs_n, jnp.zeros_like(batch.reward))
    else:
        target = losses.td3_target(batch.reward, discount, *outputs_n) if variant.twin else losses.ddpg_target(
            batch.reward, discount, *outputs_n)

    def critic_loss_fn(critic_params):
        outputs = _critic_outputs(variant, critic, critic_params, batch.obs, batch.action)
        return critic_regression(cfg, outputs, target), (_value(critic_values(cfg, outputs)),
                                                         critic_metrics(cfg, outputs))

    critic_params, critic_opt_state, critic_loss, (q, head_metrics) = apply_adam(
        cfg.critic_lr, critic_loss_fn, state.critic_params, state.critic_opt_state)

    def actor_loss_fn(actor_params):
        outputs = _critic_outputs(variant, critic, critic_params, batch.obs, actor.apply(actor_params, batch.obs))
        return losses.deterministic_actor_loss(critic_values(cfg, outputs)[0]), ()  # Q, or Q1 for twins (TD3)

    actor_params, actor_opt_state, actor_loss, _ = apply_adam(
        cfg.actor_lr, actor_loss_fn, state.actor_params, state.actor_opt_state)
    new_state = advance(state, cfg, actor_params=actor_params, critic_params=critic_params,
                        actor_opt_state=actor_opt_state, critic_opt_state=critic_opt_state)
    if variant.delay:  # TD3: the actor and both targets move only every policy_delay-th iteration
        on = state.steps % cfg.policy_delay == 0
        new_state = new_state.replace(**{
            name: tree_select(on, getattr(new_state, name), getattr(state, name))
            for name in ("actor_params", "actor_opt_state", "target_actor_params", "target_critic_params")})
    return new_state, dict(critic_loss=critic_loss, actor_loss=actor_loss, q=jnp.mean(q), **head_metrics)


def init(key: jax.Array, obs_size: int, action_size: int, config: DdpgConfig) -> AgentState:
    """DDPG: one critic, a deterministic actor."""
    return family_init(DDPG, key, obs_size, action_size, config)


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One DDPG iteration: y = r + γ(1 − terminal)·Q'(s', μ'(s')); critic, actor, targets."""
    return family_update(DDPG, state, batch, key)


def q_value(state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Q(s, a) of the online critic."""
    return family_q_value(DDPG, state, obs, action)


def critic_q_values(state: AgentState, obs: jax.Array, action: jax.Array) -> tuple[jax.Array]:
    """(Q(s, a),): DDPG's one critic."""
    return family_critic_q_values(DDPG, state, obs, action)
