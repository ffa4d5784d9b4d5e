"""SAC (Haarnoja et al. 2018) and its family: SAC-t (a learned temperature) and BRAC (a KL regulariser).

See docs/algorithm.md#baselines. The policy is the Gaussian head of
docs/algorithm.md#the-policy-head (``GaussianPolicy``: tanh-squashed if ``config.squash``, else
a tanh mean; softplus scale + ``min_scale``), the critics are twins (``TwinCritic``) regressed
on the soft clipped double-Q target

    y = r + γ(1 − terminal)·[min(Q'1, Q'2)(s', a') − α·log π_θ'(a'|s')],  a' ~ π_θ'(·|s'),

and the actor minimises mean[α·log π_θ(a|s) − min(Q1, Q2)(s, a)], a reparameterised, on the
critics just updated. One ``update`` is one iteration in the order of Algorithm 1
(docs/algorithm.md#one-iteration-and-the-loop): critic step, actor step, temperature step (if
any), target update.

``SacVariant`` holds the hooks by which a member of the family differs from SAC; each variant
is an ``Agent`` (``apaa_jax.agents.base``), and ``SAC_T`` and ``BRAC`` are SAC with their hooks,
registered as ``sac_t`` and ``brac`` (``apaa_jax.agents``). ``SacConfig`` holds SAC's agent keys; a
variant's config is a subclass of it adding the variant's own (``SacTConfig``, ``BracConfig``):

- SAC-t (Haarnoja et al. 2018b, §5 "automating entropy adjustment"): α = exp(log α),
  log α ∈ ``extra_params["log_alpha"]``, starts at log ``config.alpha`` and takes one
  Adam(``alpha_lr``) step per iteration on ``losses.sac_alpha_loss`` with the target entropy
  H̄ = ``config.target_entropy`` (paper: 0.5), after the actor step and with that step's log π
  (so α rises while the policy entropy −log π is below H̄ and falls while above). The target and
  the actor loss of an iteration use α before its step; the ``alpha`` metric is that value.
- BRAC as the APAA paper runs it: the actor loss ``losses.brac_actor_loss`` = mean[α·log π_θ(a|s)
  − min(Q1, Q2)(s, a)] + α_d·mean KL(π_θ(·|s) ‖ π_θ_old(·|s)), α_d = ``config.kl_weight`` (paper:
  0.1), θ_old the actor parameters before this update (held constant), KL in closed form
  (``losses.gaussian_kl``, valid for the squashed head too: KL is invariant under the shared
  tanh). The ``kl`` metric is the batch-mean KL inside the loss. Note: the loss is differentiated
  at θ = θ_old, where the KL is 0 and so is its gradient, so with one gradient step per
  iteration this term does not change the update.

Collection samples a ~ π_θ(·|s) and adds exploration noise (``explore``), as APAA does;
evaluation acts with the mean. ``q`` and ``q_value`` are min(Q1, Q2).

With ``agent.critic=c51`` each critic is a categorical distribution and Q its mean; the target is the
projected distribution r + γ(1 − terminal)·(z − α·log π_θ'(a'|s')) of the target critic of smaller mean,
the loss each critic's cross entropy against it (docs/algorithm.md#the-distributional-critic).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from apaa_jax.core import losses
from apaa_jax.agents.agent_config import CriticHeadConfig, EntropyConfig, GaussianPolicyConfig, field
from apaa_jax.agents.common import (AgentState, adam, advance, apply_adam,
                                    critic_atoms, critic_metrics, critic_network, critic_regression, critic_target,
                                    critic_values, distributional, gaussian_act, gaussian_policy, init_state,
                                    sample_gaussian, target_actor)
from apaa_jax.core.types import Transition

__all__ = ["init", "act", "update", "q_value", "critic_q_values", "sample_action", "entropy_bonus", "SacVariant", "SAC",
           "SAC_T", "BRAC", "SacConfig", "SacTConfig", "BracConfig", "family_init", "family_update", "family_entropy_bonus",
           "sac_actor_objective"]

Params = Any
Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class SacConfig(EntropyConfig, CriticHeadConfig, GaussianPolicyConfig):
    """SAC's agent keys: the learner's, the Gaussian head's, the critics' head's and α. The base of
    every member of the family's config: a variant's own keys go in a subclass (``SacTConfig``, ``BracConfig``)."""


@dataclasses.dataclass(frozen=True)
class SacTConfig(SacConfig):
    """SAC-t's agent keys: SAC's (α the initial temperature), the target entropy and log α's learning rate."""

    target_entropy: float = field(0.5, "SAC-t target entropy H̄ (paper: 0.5), of the whole action (log π summed over "
                                       "its dimensions); auto = −|A|/2, from the task's action size (Brax SAC's)")
    alpha_lr: float = field(3e-4, "SAC-t Adam learning rate of log α", low=0.0, low_open=True)


@dataclasses.dataclass(frozen=True)
class BracConfig(SacConfig):
    """BRAC's agent keys: SAC's and the KL weight."""

    kl_weight: float = field(0.1, "BRAC α_d, weight of KL(π_θ ‖ π_θ_old) in the actor loss", low=0.0)


def _no_extra(config: SacConfig) -> tuple[Params, optax.OptState]:
    return {}, ()


def fixed_temperature(state: AgentState) -> jax.Array:
    """α = ``config.alpha`` (SAC, BRAC)."""
    return jnp.asarray(state.config.alpha, jnp.float32)


def sac_actor_objective(config: SacConfig, q: jax.Array, logp: jax.Array, alpha: jax.Array,
                        policy: tuple[jax.Array, jax.Array], old_policy: tuple[jax.Array, jax.Array]
                        ) -> tuple[jax.Array, Metrics]:
    """SAC's actor loss (``losses.sac_actor_loss``); ``policy`` and ``old_policy`` (mean, scale) unused."""
    return losses.sac_actor_loss(q, logp, alpha), {}


def _keep_extra(state: AgentState, logp: jax.Array) -> tuple[Params, optax.OptState, Metrics]:
    return state.extra_params, state.extra_opt_state, {}


@dataclasses.dataclass(frozen=True)
class SacVariant:
    """How a member of the SAC family differs from SAC.

    - ``init_extra(config) -> (extra_params, extra_opt_state)``: what it learns besides actor and critics.
    - ``temperature(state) -> α``: the scalar temperature used by this iteration's target and actor loss.
    - ``actor_loss(config, q, logp, alpha, policy, old_policy) -> (loss, metrics)``: q = min(Q1, Q2)(s, a)
      and logp = log π_θ(a|s) [B] at the reparameterised a; ``policy`` = (mean, scale) of π_θ(·|s),
      differentiable; ``old_policy`` = (mean, scale) of the actor before this update, held constant.
    - ``update_extra(state, logp) -> (extra_params, extra_opt_state, metrics)``: after the actor step,
      with this iteration's actor log π (held constant).
    Every metrics dict must have the same keys on every iteration. A variant is an ``Agent``: its
    ``init`` and ``update`` are ``family_init`` and ``family_update`` with its hooks.
    """

    init_extra: Callable[[SacConfig], tuple[Params, optax.OptState]] = _no_extra
    temperature: Callable[[AgentState], jax.Array] = fixed_temperature
    actor_loss: Callable[..., tuple[jax.Array, Metrics]] = sac_actor_objective
    update_extra: Callable[[AgentState, jax.Array], tuple[Params, optax.OptState, Metrics]] = _keep_extra

    def init(self, key: jax.Array, obs_size: int, action_size: int, config: SacConfig) -> AgentState:
        return family_init(self, key, obs_size, action_size, config)

    def act(self, state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
        return act(state, obs, key, deterministic)

    def update(self, state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, Metrics]:
        return family_update(self, state, batch, key)

    def q_value(self, state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
        return q_value(state, obs, action)

    def critic_q_values(self, state: AgentState, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        return critic_q_values(state, obs, action)

    def sample_action(self, state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
        return sample_action(state, obs, key)

    def entropy_bonus(self, state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
        return family_entropy_bonus(self, state, obs, key)


SAC = SacVariant()


def _nets(config: SacConfig, action_size: int):
    return gaussian_policy(config, action_size), critic_network(config, atoms=critic_atoms(config))


def family_init(variant: SacVariant, key: jax.Array, obs_size: int, action_size: int,
                config: SacConfig) -> AgentState:
    """Fresh policy and twin critics, targets equal to the online networks, Adam states, the variant's extras."""
    extra_params, extra_opt_state = variant.init_extra(config)  # first: it may reject the config
    actor, critic = _nets(config, action_size)
    return init_state(actor, critic, key, obs_size, action_size, config, extra_params, extra_opt_state)


def act(state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    """The policy mean (tanh of it if squashed) if ``deterministic``, else a sample plus exploration noise."""
    cfg = state.config
    mean, scale = gaussian_policy(cfg, state.action_size).apply(state.actor_params, obs)
    return gaussian_act(mean, scale, key, deterministic, cfg)


def critic_q_values(state: AgentState, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each online critic's own Q(s, a) [N], (Q1, Q2) (with c51 each distribution's mean)."""
    _, critic = _nets(state.config, state.action_size)
    return critic_values(state.config, critic.apply(state.critic_params, obs, action))


def q_value(state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """min(Q1, Q2)(s, a) of the online critics, the value the SAC family bootstraps from."""
    return jnp.minimum(*critic_q_values(state, obs, action))


def sample_action(state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
    """ã ~ π(·|s) with no exploration noise [N, A]: the policy whose value the soft target bootstraps (its a')."""
    mean, scale = gaussian_policy(state.config, state.action_size).apply(state.actor_params, obs)
    return sample_gaussian(mean, scale, key, state.config.squash)[0]


def family_entropy_bonus(variant: SacVariant, state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
    """The entropy term of the soft value at s, as the soft target adds it: −α·log π(ã|s), ã ~ π(·|s),
    one sample per state [N], α this state's temperature (``variant.temperature``). BRAC's KL term is
    in its actor loss only, so its soft target, and this term, are SAC's."""
    mean, scale = gaussian_policy(state.config, state.action_size).apply(state.actor_params, obs)
    _, logp = sample_gaussian(mean, scale, key, state.config.squash)
    return -variant.temperature(state) * logp


def family_update(variant: SacVariant, state: AgentState, batch: Transition,
                  key: jax.Array) -> tuple[AgentState, Metrics]:
    """One iteration on a batch [B]: critic step, actor step, ``variant.update_extra``, target update."""
    cfg = state.config
    actor, critic = _nets(cfg, state.action_size)
    alpha = variant.temperature(state)
    key_next, key_actor = jax.random.split(key)

    # Soft clipped double-Q target from the target actor θ' and the target critics ω'.
    mean_n, scale_n = actor.apply(target_actor(state), batch.next_obs)
    action_n, logp_n = sample_gaussian(mean_n, scale_n, key_next, cfg.squash)
    outputs_n = critic.apply(state.target_critic_params, batch.next_obs, action_n)
    discount = batch.bootstrap_discount(cfg.discount)
    if distributional(cfg):  # the projected distribution of the target critic of smaller mean
        target = critic_target(cfg, batch.reward, discount, outputs_n, -alpha * logp_n)
    else:
        target = losses.sac_target(batch.reward, discount, *outputs_n, logp_n, alpha)

    def critic_loss_fn(critic_params):
        outputs = critic.apply(critic_params, batch.obs, batch.action)
        q1, q2 = critic_values(cfg, outputs)
        return critic_regression(cfg, outputs, target), (jnp.minimum(q1, q2), q2 - q1, critic_metrics(cfg, outputs))

    critic_params, critic_opt_state, critic_loss, (q, critic_gap, head_metrics) = apply_adam(
        cfg.critic_lr, critic_loss_fn, state.critic_params, state.critic_opt_state)

    # π_θ_old(·|s), the actor before this update (BRAC's KL); dead code, removed by XLA, for the others.
    old_policy = jax.lax.stop_gradient(actor.apply(state.actor_params, batch.obs))

    def actor_loss_fn(actor_params):
        mean, scale = actor.apply(actor_params, batch.obs)
        action, logp = sample_gaussian(mean, scale, key_actor, cfg.squash)
        # the critics just updated
        q_pi = jnp.minimum(*critic_values(cfg, critic.apply(critic_params, batch.obs, action)))
        loss, loss_metrics = variant.actor_loss(cfg, q_pi, logp, alpha, (mean, scale), old_policy)
        return loss, (logp, scale, loss_metrics)

    actor_params, actor_opt_state, actor_loss, (logp, scale, loss_metrics) = apply_adam(
        cfg.actor_lr, actor_loss_fn, state.actor_params, state.actor_opt_state)
    extra_params, extra_opt_state, extra_metrics = variant.update_extra(state, jax.lax.stop_gradient(logp))

    new_state = advance(state, cfg, actor_params=actor_params, critic_params=critic_params,
                        actor_opt_state=actor_opt_state, critic_opt_state=critic_opt_state,
                        extra_params=extra_params, extra_opt_state=extra_opt_state)
    metrics = dict(
        critic_loss=critic_loss,
        actor_loss=actor_loss,
        q=jnp.mean(q),
        critic_gap=jnp.mean(critic_gap),
        logp=jnp.mean(logp),
        policy_scale=jnp.mean(scale),
        alpha=alpha,
        **head_metrics,
        **loss_metrics,
        **extra_metrics,
    )
    return new_state, metrics


def init(key: jax.Array, obs_size: int, action_size: int, config: SacConfig) -> AgentState:
    """SAC: Gaussian policy, twin critics, fixed α."""
    return family_init(SAC, key, obs_size, action_size, config)


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, Metrics]:
    """One SAC iteration with the fixed temperature α = ``config.alpha``."""
    return family_update(SAC, state, batch, key)


def entropy_bonus(state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
    """−α·log π(ã|s), ã ~ π(·|s), at the fixed α (``family_entropy_bonus``)."""
    return family_entropy_bonus(SAC, state, obs, key)


# --------------------------------------------------------------------------- SAC-t: a learned temperature


def _init_log_alpha(config: SacTConfig) -> tuple[Params, optax.OptState]:
    if config.alpha <= 0.0:
        raise ValueError(f"agent.alpha: SAC-t learns log α from the initial α, which must be > 0; got {config.alpha}")
    params = {"log_alpha": jnp.asarray(math.log(config.alpha), jnp.float32)}
    return params, adam(config.alpha_lr).init(params)


def _learned_temperature(state: AgentState) -> jax.Array:
    """α = exp(log α), the value before this iteration's temperature step."""
    return jnp.exp(state.extra_params["log_alpha"])


def _alpha_step(state: AgentState, logp: jax.Array) -> tuple[Params, optax.OptState, Metrics]:
    """One Adam(``alpha_lr``) step on ``losses.sac_alpha_loss`` at H̄ = ``target_entropy``."""
    cfg = state.config

    def loss_fn(params):
        return losses.sac_alpha_loss(params["log_alpha"], logp, jnp.float32(cfg.target_entropy)), ()

    params, opt_state, loss, _ = apply_adam(cfg.alpha_lr, loss_fn, state.extra_params, state.extra_opt_state)
    return params, opt_state, dict(alpha_loss=loss)


SAC_T = SacVariant(init_extra=_init_log_alpha, temperature=_learned_temperature, update_extra=_alpha_step)


# --------------------------------------------------------------------------- BRAC: a KL policy regulariser


def _regularised_actor_loss(config: BracConfig, q, logp, alpha, policy, old_policy) -> tuple[jax.Array, Metrics]:
    """``losses.brac_actor_loss`` with α_d = ``kl_weight`` and the closed-form KL(π_θ ‖ π_θ_old)."""
    kl = losses.gaussian_kl(*policy, *old_policy)
    return losses.brac_actor_loss(q, logp, alpha, kl, jnp.float32(config.kl_weight)), dict(kl=jnp.mean(kl))


BRAC = SacVariant(actor_loss=_regularised_actor_loss)
