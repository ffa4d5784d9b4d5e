"""``field``, the typed field every config key is made of, and the config pieces the learners share.

Each algorithm owns its config: a frozen dataclass whose fields are exactly the agent keys
(``agent.X``) its learner reads, with their defaults, docs and ranges (``apaa.ApaaConfig``,
``ddpg.DdpgConfig``, ``ddpg.Td3Config``, ``sac.SacConfig``, ``sac.SacTConfig``,
``sac.BracConfig``). Those are built by inheritance from the pieces here:

- ``LearnerConfig``: what every learner built on ``apaa_jax.agents.common`` reads (its networks,
  Adam, the targets, the exploration noise, ``observe``) and what the loop reads (γ of its n-step
  sampling). Every algorithm's config is a subclass of it.
- ``GaussianPolicyConfig``: the Gaussian policy head (``common.gaussian_policy``, ``common.gaussian_act``).
- ``CriticHeadConfig``: the critics' head, scalar or categorical (``common.critic_network`` with
  ``common.critic_atoms`` and the other critic functions of ``common``).
- ``EntropyConfig``: the temperature α of an entropy term.

``flatten_dotted`` gives the dotted keys (``agent.actor_lr``) of a nested config mapping.

The run's config (``apaa_jax.config.TrainConfig``) holds the algorithm's config as its ``agent``
section; a key another algorithm's config has is not the run's (``apaa_jax.config``'s rule). All
are frozen and hashable: a learner's state carries its config as static data under ``jit``. This
module imports nothing of the package, so the learners need not import ``apaa_jax.config`` (which
looks the learners up by name).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

__all__ = ["field", "field_with_default", "LearnerConfig", "GaussianPolicyConfig", "CriticHeadConfig",
           "EntropyConfig", "flatten_dotted"]


def flatten_dotted(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``mapping`` with its nested mappings flattened into dotted keys, in order:
    ``{"agent": {"actor_lr": 1e-3}, "seed": 0}`` is ``{"agent.actor_lr": 1e-3, "seed": 0}``. The form in
    which overrides are given and config keys compared; values (lists and tuples too) are kept as they are."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            out.update(flatten_dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def field(default: Any, doc: str, *, low: float | None = None, high: float | None = None,
          low_open: bool = False, high_open: bool = False, choices: Sequence[Any] | None = None,
          item_low: int = 1, allow_empty: bool = False):
    """A dataclass field with a one-line doc and its allowed range or choices.

    For a tuple of ints, ``item_low`` is the least item allowed and ``allow_empty`` admits ``()``.
    """
    metadata = dict(doc=doc, low=low, high=high, low_open=low_open, high_open=high_open, choices=choices,
                    item_low=item_low, allow_empty=allow_empty)
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults")
    return dataclasses.field(default=default, metadata=metadata)


def field_with_default(base: type, name: str, default: Any):
    """Field ``name`` of config class ``base`` with another default, its doc and range kept: how a
    subclass gives an inherited key a value of its own (DDPG's target actor, ``ddpg.DdpgConfig``).
    The field keeps its place among the fields."""
    inherited = next((f for f in dataclasses.fields(base) if f.name == name), None)
    if inherited is None:
        raise TypeError(f"{base.__name__} has no field {name!r}")
    return dataclasses.field(default=default, metadata=inherited.metadata)


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """The keys every learner reads (paper Table 1; docs/algorithm.md): the base of every algorithm's config."""

    hidden_sizes: tuple[int, ...] = field((256, 256), "hidden layer sizes of every network (paper: 256, 256)")
    actor_lr: float = field(3e-4, "LR_a, Adam learning rate of the actor (policy, Λ and Γ heads)", low=0.0, low_open=True)
    critic_lr: float = field(3e-4, "LR_c, Adam learning rate of the critics", low=0.0, low_open=True)
    discount: float = field(0.99, "γ, the discount factor", low=0.0, high=1.0)
    tau_critic: float = field(0.005, "τ_c, Polyak rate of the target critics (Eq. 15)", low=0.0, high=1.0, low_open=True)
    tau_actor: float = field(1.0, "τ_a, Polyak rate of the target actor; 1 = the target actor is the actor (paper's "
                                  "Table 1); DDPG and TD3 default to 0.005 (their canonical target actor)",
                             low=0.0, high=1.0, low_open=True)
    exploration_noise_std: float = field(0.2, "scale of the Gaussian noise added to actions when collecting "
                                              "(paper's 'var 0.2' read as the scale)", low=0.0)
    critic_layer_norm: bool = field(False, "LayerNorm after each hidden layer of the critics (off in the paper)")
    normalize_observations: bool = field(False, "standardise observations by the running mean and variance of all "
                                                "collected ones, per seed (off in the paper; Brax SAC's option)")
    compute_dtype: str = field("float32", "dtype of the networks' matmuls and activations: bfloat16 = mixed "
                                          "precision (parameters, optimiser state, losses and targets stay float32)",
                               choices=("float32", "bfloat16"))


@dataclasses.dataclass(frozen=True)
class GaussianPolicyConfig(LearnerConfig):
    """The keys of the Gaussian policy head (docs/algorithm.md#the-policy-head)."""

    min_scale: float = field(1e-4, "floor added to the policy scale σ_θ(s) so log π stays finite",
                             low=0.0, low_open=True)
    squash: bool = field(True, "tanh-squash the Gaussian policy (SAC's head); false = the paper's literal head (tanh "
                               "mean, σ unbounded), whose σ runs away on the MJX tasks")


@dataclasses.dataclass(frozen=True)
class CriticHeadConfig(LearnerConfig):
    """The keys of the critics' head (docs/algorithm.md#the-distributional-critic); ``support_error``
    checks the c51 support."""

    critic: str = field("mse", "the critics' head: 'mse' regresses a scalar Q on the target (squared error); 'c51' "
                               "learns a categorical distribution on num_atoms atoms over [v_min, v_max], Q its mean "
                               "(cross entropy against the projected target; "
                               "docs/algorithm.md#the-distributional-critic)", choices=("mse", "c51"))
    num_atoms: int = field(101, "c51: atoms of the critics' fixed support", low=2)
    v_min: float = field(-1000.0, "c51: the support's lowest atom (below v_max); a target below it counts as it")
    v_max: float = field(1000.0, "c51: the support's highest atom; a target above it counts as it")

    def support_error(self) -> str | None:
        """Why [v_min, v_max] is no c51 support (one line naming the keys), or None."""
        if math.isfinite(self.v_min) and math.isfinite(self.v_max) and self.v_min < self.v_max:
            return None
        return (f"agent.v_min, agent.v_max: finite, with v_min < v_max (the c51 support); "
                f"got {self.v_min:g} and {self.v_max:g}")


@dataclasses.dataclass(frozen=True)
class EntropyConfig(LearnerConfig):
    """The temperature of an entropy term (APAA and the SAC family)."""

    alpha: float = field(0.1, "α, the fixed temperature (APAA, SAC, BRAC; SAC-t's initial value)", low=0.0)
