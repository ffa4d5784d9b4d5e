"""BRAC as the APAA paper runs it: SAC plus a KL policy regulariser in the actor loss (docs/algorithm.md#baselines).

Actor loss: ``losses.brac_actor_loss`` = mean[α·log π_θ(a|s) − min(Q1, Q2)(s, a)]
+ α_d·mean KL(π_θ(·|s) ‖ π_θ_old(·|s)), α_d = ``config.kl_weight`` (paper: 0.1), θ_old the actor
parameters before this update (held constant), KL in closed form (``losses.gaussian_kl``,
valid for the squashed head too: KL is invariant under the shared tanh). The ``kl`` metric
is the batch-mean KL inside the loss. Note: the loss is differentiated at θ = θ_old, where the
KL is 0 and so is its gradient, so with one gradient step per iteration this term does not
change the update. Everything else is SAC's update (``apaa_jax.agents.sac``), fixed α.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from apaa_jax import losses
from apaa_jax.agent_config import AgentConfig
from apaa_jax.agents import sac
from apaa_jax.agents.common import AgentState
from apaa_jax.types import Transition

__all__ = ["init", "act", "update", "q_value", "entropy_bonus", "BRAC"]


def _regularised_actor_loss(config: AgentConfig, q, logp, alpha, policy, old_policy):
    kl = losses.gaussian_kl(*policy, *old_policy)
    return losses.brac_actor_loss(q, logp, alpha, kl, jnp.float32(config.kl_weight)), dict(kl=jnp.mean(kl))


BRAC = sac.SacVariant(actor_loss=_regularised_actor_loss)

act = sac.act
q_value = sac.q_value
entropy_bonus = sac.entropy_bonus  # the KL term is in the actor loss only: the soft target is SAC's


def init(key: jax.Array, obs_size: int, action_size: int, config: AgentConfig) -> AgentState:
    """SAC's networks and state (θ_old needs no storage: it is the actor the update starts from)."""
    return sac.family_init(BRAC, key, obs_size, action_size, config)


def update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """One SAC iteration whose actor loss adds α_d·KL(π_θ ‖ π_θ_old)."""
    return sac.family_update(BRAC, state, batch, key)
