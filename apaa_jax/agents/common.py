"""What every learner shares: the state object, optimisers, Polyak averaging, Gaussian sampling, the critics' head."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from apaa_jax.core import losses, normalization
from apaa_jax.agents.agent_config import CriticHeadConfig, GaussianPolicyConfig, LearnerConfig
from apaa_jax.core.networks import Critic, GaussianPolicy, TwinCritic, compute_dtype

__all__ = ["AgentState", "observe", "record_observations", "gaussian_act", "init_state", "adam", "polyak", "sample_gaussian", "explore", "gaussian_policy", "critic_network", "apply_adam",
           "tree_select", "advance", "target_actor", "distributional", "critic_atoms", "critic_support",
           "critic_values", "critic_target", "critic_regression", "critic_metrics"]

Params = Any


@struct.dataclass
class AgentState:
    """Everything a learner needs to resume: one instance per seed (leading seed axis when vmapped).

    ``extra_params`` holds what only some algorithms learn besides actor and critic (SAC-t's
    log α); ``steps`` counts gradient iterations done (the t of k_t = 1 − β^t); ``obs_stats``
    are the running observation statistics (``apaa_jax.core.normalization``; unused unless
    ``config.normalize_observations``). The algorithms see observations through ``observe``.
    ``target_actor_params`` is ``()`` when τ_a = 1 (the paper's choice): the target actor is
    then the actor itself, not a second copy carried through every update; read it with
    ``target_actor``. ``config`` is the algorithm's config (a ``LearnerConfig`` subclass: the
    fields it reads), static under ``jit``.
    """

    actor_params: Params
    target_actor_params: Params
    critic_params: Params
    target_critic_params: Params
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    extra_params: Params
    extra_opt_state: optax.OptState
    steps: jax.Array
    obs_stats: normalization.RunningStats
    config: LearnerConfig = struct.field(pytree_node=False)
    obs_size: int = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)


def init_state(actor, critic, key: jax.Array, obs_size: int, action_size: int, config: LearnerConfig,
               extra_params: Params = None, extra_opt_state: optax.OptState = ()) -> AgentState:
    """Fresh ``actor`` and ``critic`` modules' parameters, targets equal to them, Adam states, 0 updates."""
    k_actor, k_critic = jax.random.split(key)
    obs = jnp.zeros((1, obs_size), jnp.float32)
    actor_params = actor.init(k_actor, obs)
    critic_params = critic.init(k_critic, obs, jnp.zeros((1, action_size), jnp.float32))
    return AgentState(
        actor_params=actor_params,
        target_actor_params=actor_params if _separate_target_actor(config) else (),
        critic_params=critic_params,
        target_critic_params=critic_params,
        actor_opt_state=adam(config.actor_lr).init(actor_params),
        critic_opt_state=adam(config.critic_lr).init(critic_params),
        extra_params={} if extra_params is None else extra_params,
        extra_opt_state=extra_opt_state,
        steps=jnp.zeros((), jnp.int32),
        obs_stats=normalization.init_stats(obs_size),
        config=config,
        obs_size=obs_size,
        action_size=action_size,
    )


def adam(learning_rate: float) -> optax.GradientTransformation:
    """Adam (the paper's optimiser, Table 1) with its moments kept as one vector per network.

    ``optax.flatten`` concatenates the parameter leaves, so Adam's arithmetic is a few device
    operations per update instead of a few per leaf; each element moves exactly as in
    ``optax.adam`` (``tests/test_apaa_agent.py``). The update is launch-bound, so fewer operations
    make the fast loop faster (BENCHMARKS.md).
    """
    return optax.flatten(optax.adam(learning_rate))


def apply_adam(learning_rate: float, loss_fn, params: Params, opt_state: optax.OptState, *args):
    """One Adam step on ``loss_fn(params, *args) -> (loss, aux)``; returns (params, opt_state, loss, aux)."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    updates, opt_state = adam(learning_rate).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, aux


def polyak(target: Params, online: Params, tau: float) -> Params:
    """ω' ← τ·ω + (1 − τ)·ω' (Eq. 15); τ = 1 returns ``online`` itself, exactly."""
    if tau == 1.0:
        return online
    return optax.incremental_update(online, target, tau)


def _separate_target_actor(config: LearnerConfig) -> bool:
    return config.tau_actor < 1.0


def target_actor(state: AgentState) -> Params:
    """The target actor's parameters (θ' of Eq. 8, with λ', μ' for APAA): the Polyak-averaged
    copy when τ_a < 1 (Eq. 15), the actor's own when τ_a = 1 (the target actor *is* the current
    actor; docs/algorithm.md#targets-and-polyak-averaging). Not storing that copy keeps a jitted
    loop of updates from copying every actor leaf into a second carried buffer on each iteration."""
    return state.target_actor_params if _separate_target_actor(state.config) else state.actor_params


def advance(state: AgentState, config: LearnerConfig, *, actor_params: Params, critic_params: Params,
            actor_opt_state: optax.OptState, critic_opt_state: optax.OptState, **extra) -> AgentState:
    """The state after one gradient iteration: the new online networks and optimiser states, both
    target networks moved toward them by Polyak averaging (Eq. 15, ``tau_actor`` / ``tau_critic``;
    none to move for the actor when τ_a = 1, ``target_actor``),
    ``steps`` + 1; ``extra`` replaces further fields (SAC-t's ``extra_params``)."""
    return state.replace(
        actor_params=actor_params,
        target_actor_params=(polyak(state.target_actor_params, actor_params, config.tau_actor)
                             if _separate_target_actor(config) else ()),
        critic_params=critic_params,
        target_critic_params=polyak(state.target_critic_params, critic_params, config.tau_critic),
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        steps=state.steps + 1,
        **extra,
    )


def tree_select(pred: jax.Array, on_true: Params, on_false: Params) -> Params:
    """Leafwise ``jnp.where(pred, on_true, on_false)`` of two same-structured trees, ``pred`` a scalar.

    The jit- and vmap-safe way to skip an update on some iterations (TD3's delayed actor):
    both branches are computed and one is kept, with no Python branch on a traced value.
    """
    return jax.tree.map(lambda t, f: jnp.where(pred, t, f), on_true, on_false)


def gaussian_policy(config: GaussianPolicyConfig, action_size: int) -> GaussianPolicy:
    return GaussianPolicy(config.hidden_sizes, action_size, config.min_scale, config.squash,
                          compute_dtype(config.compute_dtype))


def critic_network(config: LearnerConfig, twin: bool = True, atoms: int = 0) -> Critic | TwinCritic:
    """The critics of ``config``: twins (Q1, Q2) or, unless ``twin``, one Q; each a scalar, or with
    ``atoms`` = K > 0 the logits of a distribution on K atoms (``critic_atoms``)."""
    return (TwinCritic if twin else Critic)(config.hidden_sizes, config.critic_layer_norm,
                                            compute_dtype(config.compute_dtype), atoms)


# --------------------------------------------------------------------------- the critics' head (agent.critic)
# A critic's outputs are its Q (``critic=mse``) or the logits of its distribution on ``critic_support``
# (``critic=c51``; docs/algorithm.md#the-distributional-critic). The functions below take a tuple of the
# outputs of one or two critics, so the twin-critic family and DDPG share them; APAA's pairwise critic
# composes the same pieces with Γ (``losses.apaa_categorical_target``, ``losses.apaa_categorical_critic_loss``).


def distributional(config: CriticHeadConfig) -> bool:
    """Whether the critics are categorical (``critic=c51``)."""
    return config.critic == "c51"


def critic_atoms(config: CriticHeadConfig) -> int:
    """The ``atoms`` of ``critic_network`` for ``config``'s critics: ``num_atoms`` with c51, 0 (a scalar Q) with mse."""
    return config.num_atoms if distributional(config) else 0


def critic_support(config: CriticHeadConfig) -> jax.Array:
    """The c51 support z: ``num_atoms`` atoms evenly spaced from ``v_min`` to ``v_max`` [K]."""
    return jnp.linspace(config.v_min, config.v_max, config.num_atoms, dtype=jnp.float32)


def critic_values(config: CriticHeadConfig, outputs: tuple[jax.Array, ...]) -> tuple[jax.Array, ...]:
    """Each critic's Q(s, a) [...]: its output itself (mse), or its distribution's mean (c51)."""
    if not distributional(config):
        return tuple(outputs)
    support = critic_support(config)
    return tuple(losses.categorical_mean(jax.nn.softmax(logits), support) for logits in outputs)


def critic_target(config: CriticHeadConfig, reward: jax.Array, discount: jax.Array, next_outputs: tuple[jax.Array, ...],
                  bonus_next: jax.Array) -> jax.Array:
    """The c51 target [B, K] from the target critics' logits at (s', a'): one critic's projected target
    (``losses.categorical_target``) or, for twins, the one of smaller mean (``losses.categorical_twin_target``);
    ``bonus_next`` [B] the entropy term added to every atom (zeros without one)."""
    support = critic_support(config)
    probs = tuple(jax.nn.softmax(logits) for logits in next_outputs)
    if len(probs) == 2:
        return losses.categorical_twin_target(reward, discount, *probs, support, bonus_next)
    return losses.categorical_target(reward, discount, *probs, support, bonus_next)


def critic_regression(config: CriticHeadConfig, outputs: tuple[jax.Array, ...], target: jax.Array) -> jax.Array:
    """The critic loss of one or two critics on a shared target: squared error (mse: ``losses.td_critic_loss``,
    ``losses.twin_critic_loss``) or each critic's cross entropy against the projected target, summed (c51:
    ``losses.categorical_cross_entropy``)."""
    if not distributional(config):
        return (losses.twin_critic_loss(*outputs, target) if len(outputs) == 2
                else losses.td_critic_loss(*outputs, target))
    ces = [losses.categorical_cross_entropy(jax.nn.log_softmax(logits), target) for logits in outputs]
    return ces[0] + ces[1] if len(ces) == 2 else ces[0]


def critic_metrics(config: CriticHeadConfig, outputs: tuple[jax.Array, ...]) -> dict[str, jax.Array]:
    """What the critics' head adds to an update's metrics: nothing (mse), or ``critic_entropy``, the mean
    entropy −Σ_j p_j·log p_j of the critics' distributions on the batch, in nats (c51; log K at most)."""
    if not distributional(config):
        return {}
    log_probs = jnp.stack([jax.nn.log_softmax(logits) for logits in outputs])
    return dict(critic_entropy=-jnp.mean(jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)))


def sample_gaussian(mean: jax.Array, scale: jax.Array, key: jax.Array, squash: bool):
    """Reparameterised a = μ + σ·ε (tanh of it when ``squash``) and log π(a|s), summed over actions."""
    raw = mean + scale * jax.random.normal(key, mean.shape, mean.dtype)
    logp = losses.gaussian_log_prob(raw, mean, scale)
    if not squash:
        return raw, logp
    action = jnp.tanh(raw)
    # log|d tanh(u)/du| = 2·(log 2 − u − softplus(−2u)), numerically stable
    log_det = jnp.sum(2.0 * (jnp.log(2.0) - raw - jax.nn.softplus(-2.0 * raw)), axis=-1)
    return action, logp - log_det


def gaussian_act(mean: jax.Array, scale: jax.Array, key: jax.Array, deterministic: bool,
                 config: GaussianPolicyConfig) -> jax.Array:
    """The env action of a Gaussian policy: its mean (tanh of it if squashed) when ``deterministic``,
    else a sample plus exploration noise."""
    if deterministic:
        return jnp.clip(jnp.tanh(mean) if config.squash else mean, -1.0, 1.0)
    k_sample, k_noise = jax.random.split(key)
    action, _ = sample_gaussian(mean, scale, k_sample, config.squash)
    return explore(action, k_noise, config.exploration_noise_std)


def explore(action: jax.Array, key: jax.Array, noise_std: float) -> jax.Array:
    """The collected action clip(a + ε_x, −1, 1), ε_x ~ N(0, noise_std²) (docs/algorithm.md#the-policy-head)."""
    noise = noise_std * jax.random.normal(key, action.shape, action.dtype)
    return jnp.clip(action + noise, -1.0, 1.0)


def observe(state: AgentState, obs: jax.Array) -> jax.Array:
    """The observation as the learner sees it: normalised if ``normalize_observations``, else as is."""
    if not state.config.normalize_observations:
        return obs
    return normalization.normalize(state.obs_stats, obs)


def record_observations(state: AgentState, obs: jax.Array) -> AgentState:
    """Fold a batch of collected observations [N, obs_size] into the running statistics (if used)."""
    if not state.config.normalize_observations:
        return state
    return state.replace(obs_stats=normalization.update_stats(state.obs_stats, obs))
