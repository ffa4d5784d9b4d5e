"""A variant of SAC added from outside the package (docs/architecture.md#adding-an-algorithm).

SAC whose actor loss adds c·mean‖μ_θ(s)‖², c = ``agent.mean_penalty``: the policy pays for a mean
far from the middle of the action box. The variant is SAC's update with one hook of its own
(``apaa_jax.agents.sac.SacVariant``'s ``actor_loss``) and its config SAC's with one key more (a
subclass of ``SacConfig``); its metric ``mean_penalty`` is the batch mean ‖μ_θ(s)‖².
tests/test_registry.py registers it:

    register(Algorithm("mean_penalised_sac", MEAN_PENALISED_SAC, config=MeanPenaltyConfig, label="SAC + mean penalty"))
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from apaa_jax.agents.agent_config import field
from apaa_jax.agents.sac import SacConfig, SacVariant, sac_actor_objective


@dataclasses.dataclass(frozen=True)
class MeanPenaltyConfig(SacConfig):
    """SAC's agent keys and the penalty's weight."""

    mean_penalty: float = field(0.1, "c, weight of the policy mean's penalty c·mean‖μ_θ(s)‖² in the actor loss",
                                low=0.0)


def _penalised_actor_loss(config: MeanPenaltyConfig, q, logp, alpha, policy, old_policy):
    """SAC's actor loss plus c·mean‖μ_θ(s)‖², μ_θ(s) the policy's mean (before the squash)."""
    loss, metrics = sac_actor_objective(config, q, logp, alpha, policy, old_policy)
    penalty = jnp.mean(jnp.sum(policy[0] ** 2, axis=-1))
    return loss + config.mean_penalty * penalty, dict(metrics, mean_penalty=penalty)


MEAN_PENALISED_SAC = SacVariant(actor_loss=_penalised_actor_loss)
