"""SAC-t: SAC with a learned temperature (Haarnoja et al. 2018b, §5 "automating entropy adjustment").

docs/algorithm.md#baselines: α = exp(log α), log α ∈ ``extra_params["log_alpha"]``, starts at log ``config.alpha``
and takes one Adam(``alpha_lr``) step per iteration on ``losses.sac_alpha_loss`` with the
target entropy H̄ = ``config.target_entropy`` (paper: 0.5), after the actor step and with that
step's log π (so α rises while the policy entropy −log π is below H̄ and falls while above).
The target and the actor loss of an iteration use α before its step; the ``alpha`` metric
is that value. Everything else is SAC's update (``apaa_jax.agents.sac``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from apaa_jax import losses
from apaa_jax.agent_config import AgentConfig
from apaa_jax.agents import sac
from apaa_jax.agents.common import AgentState, adam, apply_adam
from apaa_jax.types import Transition

__all__ = ["init", "act", "update", "q_value", "entropy_bonus", "SAC_T"]


def _init_log_alpha(config: AgentConfig):
    if config.alpha <= 0.0:
        raise ValueError(f"agent.alpha: SAC-t learns log α from the initial α, which must be > 0; got {config.alpha}")
    params = {"log_alpha": jnp.asarray(math.log(config.alpha), jnp.float32)}
    return params, adam(config.alpha_lr).init(params)


def _learned_temperature(state: AgentState) -> jax.Array:
    return jnp.exp(state.extra_params["log_alpha"])


def _alpha_step(state: AgentState, logp: jax.Array):
    cfg = state.config

    def loss_fn(params):
        return losses.sac_alpha_loss(params["log_alpha"], logp, jnp.float32(cfg.target_entropy)), ()

    params, opt_state, loss, _ = apply_adam(cfg.alpha_lr, loss_fn, state.extra_params, state.extra_opt_state)
    return params, opt_state, dict(alpha_loss=loss)


SAC_T = sac.SacVariant(init_extra=_init_log_alpha, temperature=_learned_temperature, update_extra=_alpha_step)

act = sac.act
q_value = sac.q_value


def init(key: jax.Array, obs_size: int, action_size: int, config: AgentConfig) -> AgentState:
    """SAC's networks plus log α = log ``config.alpha`` and its Adam state."""
    return sac.family_init(SAC_T, key, obs_size, action_size, config)


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One SAC iteration at α = exp(log α), then one Adam step on log α."""
    return sac.family_update(SAC_T, state, batch, key)


def entropy_bonus(state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
    """−α·log π(ã|s), ã ~ π(·|s), at the learned α = exp(log α) (``sac.family_entropy_bonus``)."""
    return sac.family_entropy_bonus(SAC_T, state, obs, key)
