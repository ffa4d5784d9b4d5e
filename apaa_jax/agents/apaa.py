"""APAA: adaptive pairwise critics with adaptive asymptotic entropy (SPEC §1–§4, Algorithm 1).

Actor parameters are (θ, λ, μ) together — the Gaussian policy, the ARV head Λ_λ and the ARW
head Γ_μ — under one Adam optimiser; the two critics (ω¹, ω²) under another.
One ``update`` is one iteration of Algorithm 1: critic step, actor step, target update.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from apaa_jax import losses
from apaa_jax.agents.common import AgentState, adam, apply_adam, explore, gaussian_policy, polyak, sample_gaussian
from apaa_jax.config import AgentConfig
from apaa_jax.networks import StateGate, TwinCritic
from apaa_jax.types import Transition

__all__ = ["init", "act", "update", "q_value"]


def _nets(config: AgentConfig, action_size: int):
    return (
        gaussian_policy(config, action_size),
        StateGate(config.hidden_sizes),  # Λ_λ(s), the adaptive random variable
        StateGate(config.hidden_sizes),  # Γ_μ(s), the adaptive random weight
        TwinCritic(config.hidden_sizes, config.critic_layer_norm),
    )


def init(key: jax.Array, obs_size: int, action_size: int, config: AgentConfig) -> AgentState:
    """Fresh parameters, targets equal to the online networks, Adam states, t = 0."""
    policy, lam, gate, critic = _nets(config, action_size)
    k_pol, k_lam, k_gate, k_crit = jax.random.split(key, 4)
    obs = jnp.zeros((1, obs_size), jnp.float32)
    act_ = jnp.zeros((1, action_size), jnp.float32)
    actor_params = {
        "policy": policy.init(k_pol, obs),
        "lam": lam.init(k_lam, obs),
        "gate": gate.init(k_gate, obs),
    }
    critic_params = critic.init(k_crit, obs, act_)
    return AgentState(
        actor_params=actor_params,
        target_actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=critic_params,
        actor_opt_state=adam(config.actor_lr).init(actor_params),
        critic_opt_state=adam(config.critic_lr).init(critic_params),
        extra_params={},
        extra_opt_state=(),
        steps=jnp.zeros((), jnp.int32),
        config=config,
        obs_size=obs_size,
        action_size=action_size,
    )


def act(state: AgentState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    """The environment action: the policy mean if ``deterministic``, else a sample plus exploration noise."""
    cfg = state.config
    policy = gaussian_policy(cfg, state.action_size)
    mean, scale = policy.apply(state.actor_params["policy"], obs)
    if deterministic:
        return jnp.clip(jnp.tanh(mean) if cfg.squash else mean, -1.0, 1.0)
    k_sample, k_noise = jax.random.split(key)
    action, _ = sample_gaussian(mean, scale, k_sample, cfg.squash)
    return explore(action, k_noise, cfg.exploration_noise_std)


def q_value(state: AgentState, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The pairwise value estimate Q(s,a) = (1 − Γ(s))·Q1 + Γ(s)·Q2 (Eq. 9)."""
    _, _, gate_net, critic = _nets(state.config, state.action_size)
    q1, q2 = critic.apply(state.critic_params, obs, action)
    return losses.pairwise_q(q1, q2, gate_net.apply(state.actor_params["gate"], obs))


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One iteration of Algorithm 1 on a batch [B]: critic step, actor step, target update."""
    cfg = state.config
    policy, lam_net, gate_net, critic = _nets(cfg, state.action_size)
    k = losses.asymptotic_k(state.steps, cfg.beta)
    alpha = jnp.asarray(cfg.alpha, jnp.float32)
    key_next, key_actor = jax.random.split(key)

    # Target of Eq. 8 from the target actor (θ', λ', μ') and the target critics ω'.
    target_actor = state.target_actor_params
    mean_n, scale_n = policy.apply(target_actor["policy"], batch.next_obs)
    action_n, logp_n = sample_gaussian(mean_n, scale_n, key_next, cfg.squash)
    q1_n, q2_n = critic.apply(state.target_critic_params, batch.next_obs, action_n)
    discount = cfg.discount * (1.0 - batch.terminal)
    target = losses.apaa_target(
        batch.reward, discount, q1_n, q2_n,
        gate_net.apply(target_actor["gate"], batch.next_obs),
        lam_net.apply(target_actor["lam"], batch.next_obs),
        logp_n, k, alpha,
    )
    gate = gate_net.apply(state.actor_params["gate"], batch.obs)  # Γ_μ(s), constant for the critics

    def critic_loss_fn(critic_params):
        q1, q2 = critic.apply(critic_params, batch.obs, batch.action)
        return losses.apaa_critic_loss(q1, q2, gate, target, cfg.critic_loss), losses.pairwise_q(q1, q2, gate)

    critic_params, critic_opt_state, critic_loss, q = apply_adam(
        cfg.critic_lr, critic_loss_fn, state.critic_params, state.critic_opt_state)

    def actor_loss_fn(actor_params):
        mean, scale = policy.apply(actor_params["policy"], batch.obs)
        action, logp = sample_gaussian(mean, scale, key_actor, cfg.squash)
        q1, q2 = critic.apply(critic_params, batch.obs, action)  # the critics just updated
        gate_s = gate_net.apply(actor_params["gate"], batch.obs)
        lam_s = lam_net.apply(actor_params["lam"], batch.obs)
        loss = losses.apaa_actor_loss(q1, q2, gate_s, lam_s, logp, k, alpha)
        return loss, dict(gate=gate_s, lam=lam_s, logp=logp, scale=scale)

    actor_params, actor_opt_state, actor_loss, aux = apply_adam(
        cfg.actor_lr, actor_loss_fn, state.actor_params, state.actor_opt_state)

    new_state = state.replace(
        actor_params=actor_params,
        target_actor_params=polyak(state.target_actor_params, actor_params, cfg.tau_actor),
        critic_params=critic_params,
        target_critic_params=polyak(state.target_critic_params, critic_params, cfg.tau_critic),
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        steps=state.steps + 1,
    )
    metrics = dict(
        critic_loss=critic_loss,
        actor_loss=actor_loss,
        q=jnp.mean(q),
        gate=jnp.mean(aux["gate"]),
        lam=jnp.mean(aux["lam"]),
        k=k,
        logp=jnp.mean(aux["logp"]),
        policy_scale=jnp.mean(aux["scale"]),
    )
    return new_state, metrics
