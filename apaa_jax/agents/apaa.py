"""APAA: adaptive pairwise critics with adaptive asymptotic entropy (Algorithm 1; docs/algorithm.md).

Actor parameters are (θ, λ, μ) together — the Gaussian policy, the ARV head Λ_λ and the ARW
head Γ_μ, one ``APAAActor`` — under one Adam optimiser; the two critics (ω¹, ω²) under
another. One ``update`` is one iteration of Algorithm 1: critic step, actor step, target
update. The actor's outputs on s are computed once per update (``jax.vjp``) and serve both
the critic step (Γ_μ(s), held constant) and the actor step.

With ``agent.critic=c51`` the pairwise critic is a mixture of two categorical critics: Γ mixes their
probabilities, (1 − Γ)·p1 + Γ·p2, whose mean is Eq. 9's Q. The target is the target critics' mixture at
(s', a') with its atoms moved by Eq. 8 and projected (``losses.apaa_categorical_target``), the critic loss
the mixture's cross entropy against it, or each critic's own (``critic_loss=independent``); the actor step
uses the critics' means, so Eq. 14 (∂J/∂Γ = Q2 − Q1) holds unchanged
(docs/algorithm.md#the-distributional-critic).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from apaa_jax.core import losses
from apaa_jax.agents.agent_config import CriticHeadConfig, EntropyConfig, GaussianPolicyConfig, field
from apaa_jax.agents.common import (AgentState, adam, advance, apply_adam, critic_atoms, critic_metrics, critic_network,
                                    critic_support, critic_values, distributional, gaussian_act, init_state,
                                    sample_gaussian, target_actor)
from apaa_jax.core.networks import APAAActor, TwinCritic, compute_dtype
from apaa_jax.core.types import Transition

__all__ = ["init", "act", "update", "q_value", "critic_q_values", "sample_action", "entropy_bonus", "ApaaConfig"]


@dataclasses.dataclass(frozen=True)
class ApaaConfig(EntropyConfig, CriticHeadConfig, GaussianPolicyConfig):
    """APAA's agent keys: the learner's, the Gaussian head's, the critics' head's, α fixed, β of k_t, the critic loss."""

    beta: float = field(0.9995, "β, rise rate of the asymptotic variable k_t = 1 − β^t", low=0.0, high=1.0,
                        low_open=True, high_open=True)
    critic_loss: str = field("joint", "APAA critic loss: 'joint' regresses the pairwise Q (Eq. 9-10), "
                                      "'independent' regresses Q1 and Q2 each", choices=("joint", "independent"))


def _nets(config: ApaaConfig, action_size: int) -> tuple[APAAActor, TwinCritic]:
    return (APAAActor(config.hidden_sizes, action_size, config.min_scale, config.squash,
                      compute_dtype(config.compute_dtype)), critic_network(config, atoms=critic_atoms(config)))


def init(key: jax.Array, obs_size: int, action_size: int, config: ApaaConfig) -> AgentState:
    """Fresh parameters, targets equal to the online networks, Adam states, t = 0."""
    actor, critic = _nets(config, action_size)
    return init_state(actor, critic, key, obs_size, action_size, config)


def act(state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    """The environment action: the policy mean if ``deterministic``, else a sample plus exploration noise."""
    cfg = state.config
    actor, _ = _nets(cfg, state.action_size)
    mean, scale, _, _ = actor.apply(state.actor_params, obs)
    return gaussian_act(mean, scale, key, deterministic, cfg)


def critic_q_values(state: AgentState, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each online critic's own Q(s, a) [N], (Q1, Q2): what Eq. 9 mixes (with c51 each distribution's mean)."""
    _, critic = _nets(state.config, state.action_size)
    return critic_values(state.config, critic.apply(state.critic_params, obs, action))


def q_value(state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The pairwise value estimate Q(s,a) = (1 − Γ(s))·Q1 + Γ(s)·Q2 (Eq. 9); with c51 the mixture's mean."""
    actor, _ = _nets(state.config, state.action_size)
    q1, q2 = critic_q_values(state, obs, action)
    return losses.pairwise_q(q1, q2, actor.apply(state.actor_params, obs)[3])


def sample_action(state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
    """ã ~ π(·|s) with no exploration noise [N, A]: the policy whose value Eq. 8's target bootstraps (its a')."""
    actor, _ = _nets(state.config, state.action_size)
    mean, scale, _, _ = actor.apply(state.actor_params, obs)
    return sample_gaussian(mean, scale, key, state.config.squash)[0]


def entropy_bonus(state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
    """The entropy term of APAA's soft value at s, as its target adds it (Eq. 3, Eq. 8):
    −α·(Λ(s) + k_t)·log π(ã|s), ã ~ π(·|s), one sample per state [N]."""
    cfg = state.config
    actor, _ = _nets(cfg, state.action_size)
    mean, scale, lam, _ = actor.apply(state.actor_params, obs)
    _, logp = sample_gaussian(mean, scale, key, cfg.squash)
    return -cfg.alpha * (lam + losses.asymptotic_k(state.steps, cfg.beta)) * logp


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One iteration of Algorithm 1 on a batch [B]: critic step, actor step, target update."""
    cfg = state.config
    actor, critic = _nets(cfg, state.action_size)
    k = losses.asymptotic_k(state.steps, cfg.beta)
    alpha = jnp.asarray(cfg.alpha, jnp.float32)
    key_next, key_actor = jax.random.split(key)

    # Target of Eq. 8 from the target actor (θ', λ', μ') and the target critics ω'.
    mean_n, scale_n, lam_n, gate_n = actor.apply(target_actor(state), batch.next_obs)
    action_n, logp_n = sample_gaussian(mean_n, scale_n, key_next, cfg.squash)
    outputs_n = critic.apply(state.target_critic_params, batch.next_obs, action_n)
    discount = batch.bootstrap_discount(cfg.discount)
    if distributional(cfg):  # the target critics' mixture by Γ'(s'), its atoms moved by Eq. 8 and projected
        probs1_n, probs2_n = (jax.nn.softmax(logits) for logits in outputs_n)
        target = losses.apaa_categorical_target(batch.reward, discount, probs1_n, probs2_n, gate_n, lam_n, logp_n, k,
                                                alpha, critic_support(cfg))
    else:
        target = losses.apaa_target(batch.reward, discount, *outputs_n, gate_n, lam_n, logp_n, k, alpha)
    pairwise_loss = losses.apaa_categorical_critic_loss if distributional(cfg) else losses.apaa_critic_loss

    # The actor's outputs on s, once: Γ_μ(s) for the critic step, all four for the actor step.
    outputs, actor_vjp = jax.vjp(lambda p: actor.apply(p, batch.obs), state.actor_params)
    gate = outputs[3]

    def critic_loss_fn(critic_params):
        critic_outputs = critic.apply(critic_params, batch.obs, batch.action)
        q1, q2 = critic_values(cfg, critic_outputs)
        return pairwise_loss(*critic_outputs, gate, target, cfg.critic_loss), (
            losses.pairwise_q(q1, q2, gate), q2 - q1, critic_metrics(cfg, critic_outputs))

    critic_params, critic_opt_state, critic_loss, (q, critic_gap, head_metrics) = apply_adam(
        cfg.critic_lr, critic_loss_fn, state.critic_params, state.critic_opt_state)

    def actor_loss_fn(outputs):
        mean, scale, lam, gate = outputs
        action, logp = sample_gaussian(mean, scale, key_actor, cfg.squash)
        q1, q2 = critic_values(cfg, critic.apply(critic_params, batch.obs, action))  # the critics just updated
        return losses.apaa_actor_loss(q1, q2, gate, lam, logp, k, alpha), logp

    # Eq. 12-14 by the chain rule: d(loss)/d(outputs), then back through the actor networks.
    (actor_loss, logp), output_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(outputs)
    (actor_grads,) = actor_vjp(output_grads)
    updates, actor_opt_state = adam(cfg.actor_lr).update(actor_grads, state.actor_opt_state, state.actor_params)
    actor_params = optax.apply_updates(state.actor_params, updates)

    new_state = advance(state, cfg, actor_params=actor_params, critic_params=critic_params,
                        actor_opt_state=actor_opt_state, critic_opt_state=critic_opt_state)
    _, scale, lam, gate = outputs
    metrics = dict(
        critic_loss=critic_loss,
        actor_loss=actor_loss,
        q=jnp.mean(q),
        critic_gap=jnp.mean(critic_gap),
        # Γ's weight on the larger critic (Eq. 14 moves Γ toward it), and how far that lifts the pairwise Q
        # above min(Q1, Q2), the clipped double-Q of SAC and TD3: Γ·(Q2 − Q1) − min(Q2 − Q1, 0) = Q_Γ − min(Q1, Q2).
        larger_critic_weight=jnp.mean(jnp.where(critic_gap > 0, gate, 1.0 - gate)),
        q_above_min=jnp.mean(gate * critic_gap - jnp.minimum(critic_gap, 0.0)),
        gate=jnp.mean(gate),
        lam=jnp.mean(lam),
        k=k,
        logp=jnp.mean(logp),
        policy_scale=jnp.mean(scale),
        **head_metrics,
    )
    return new_state, metrics
