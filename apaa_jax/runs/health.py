"""A run's health after each epoch, read off its epoch summary: the non-finite guard and the
warning that the policy scale is diverging."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from apaa_jax.agents.agent_config import GaussianPolicyConfig
from apaa_jax.config import TrainConfig
from apaa_jax.core.errors import NonFiniteError

__all__ = ["check_finite", "DIVERGING_SCALE", "diverging_scale_warning", "rows_diverged"]

# Actions live in [-1, 1]: a policy scale this large means the Gaussian head's σ is running away.
DIVERGING_SCALE = 100.0


def _seed_list(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)]


def check_finite(summary: Mapping[str, np.ndarray], env_steps: int) -> None:
    """``NonFiniteError`` naming the loss (``critic_loss``, ``actor_loss``) or the parameters and the
    seeds where an epoch's summary is NaN or Inf."""
    for name in ("critic_loss", "actor_loss"):
        if name in summary and not np.all(np.isfinite(summary[name])):
            raise NonFiniteError(name, env_steps, _seed_list(~np.isfinite(summary[name])))
    if not np.all(summary["params_finite"]):
        raise NonFiniteError("parameters", env_steps, _seed_list(~summary["params_finite"]))


def diverging_scale_warning(cfg: TrainConfig, summary: Mapping[str, np.ndarray], env_steps: int) -> str | None:
    """A one-line warning when some seed's mean policy scale σ_θ(s) passed ``DIVERGING_SCALE``, else None.

    The paper's literal head (``agent.squash=false``: unsquashed Gaussian, softplus σ with a floor
    and no ceiling) lets the entropy bonus grow σ without bound once the critics stop opposing it
    (docs/algorithm.md#the-policy-head; measurements in docs/results.md).
    """
    scale = summary.get("policy_scale")
    if scale is None:
        return None
    big = np.asarray(scale) > DIVERGING_SCALE
    if not big.any():
        return None
    literal_head = isinstance(cfg.agent, GaussianPolicyConfig) and not cfg.agent.squash
    fix = ("agent.squash=true (the tanh-squashed head) bounds it" if literal_head
           else "lower agent.alpha or the learning rates")
    return (f"warning: policy scale σ reached {float(np.max(scale)):.3g} in seed(s) {_seed_list(big)} by env step "
            f"{env_steps:,} (actions are in [-1, 1]): the policy is diverging; {fix}")


def rows_diverged(rows: Sequence[Mapping[str, Any]]) -> bool:
    """Did some seed's policy scale pass ``DIVERGING_SCALE`` in ``rows`` (a resumed run's rows read back
    from metrics.jsonl included, where a NaN is null)?"""
    for row in rows:
        scales = (row.get("per_seed") or {}).get("policy_scale") or []
        if any(s is not None and s > DIVERGING_SCALE for s in scales):
            return True
    return False
