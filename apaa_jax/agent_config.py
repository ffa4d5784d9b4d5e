"""The learner's hyperparameters, ``AgentConfig``, and ``field``, the typed field every config key is made of.

Every learner in ``apaa_jax.agents`` takes an ``AgentConfig``; ``apaa_jax.config.TrainConfig``
holds one as its ``agent`` section and builds, validates and serialises it with the rest of the
run's keys. This module imports nothing of the package, so the learners need not import the
config module (which looks the learners up by name).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

__all__ = ["AgentConfig", "field"]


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


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Learner hyperparameters (paper Table 1; docs/algorithm.md)."""

    hidden_sizes: tuple[int, ...] = field((256, 256), "hidden layer sizes of every network (paper: 256, 256)")
    actor_lr: float = field(3e-4, "LR_a, Adam learning rate of the actor (policy, Λ and Γ heads)", low=0.0, low_open=True)
    critic_lr: float = field(3e-4, "LR_c, Adam learning rate of the critics", low=0.0, low_open=True)
    discount: float = field(0.99, "γ, the discount factor", low=0.0, high=1.0)
    tau_critic: float = field(0.005, "τ_c, Polyak rate of the target critics (Eq. 15)", low=0.0, high=1.0, low_open=True)
    tau_actor: float = field(1.0, "τ_a, Polyak rate of the target actor; 1 = the target actor is the actor (paper's "
                                  "Table 1); DDPG and TD3 default to 0.005 (their canonical target actor)",
                             low=0.0, high=1.0, low_open=True)
    alpha: float = field(0.1, "α, the fixed temperature (APAA, SAC, BRAC; SAC-t's initial value)", low=0.0)
    beta: float = field(0.9995, "β, rise rate of the asymptotic variable k_t = 1 − β^t", low=0.0, high=1.0,
                        low_open=True, high_open=True)
    exploration_noise_std: float = field(0.2, "scale of the Gaussian noise added to actions when collecting "
                                              "(paper's 'var 0.2' read as the scale)", low=0.0)
    min_scale: float = field(1e-4, "floor added to the policy scale σ_θ(s) so log π stays finite",
                             low=0.0, low_open=True)
    squash: bool = field(True, "tanh-squash the Gaussian policy (SAC's head); false = the paper's literal head (tanh "
                               "mean, σ unbounded), whose σ runs away on the MJX tasks")
    critic_loss: str = field("joint", "APAA critic loss: 'joint' regresses the pairwise Q (Eq. 9-10), "
                                      "'independent' regresses Q1 and Q2 each", choices=("joint", "independent"))
    critic: str = field("mse", "the critics' head: 'mse' regresses a scalar Q on the target (squared error); 'c51' "
                               "learns a categorical distribution on num_atoms atoms over [v_min, v_max], Q its mean "
                               "(cross entropy against the projected target; "
                               "docs/algorithm.md#the-distributional-critic)", choices=("mse", "c51"))
    num_atoms: int = field(101, "c51: atoms of the critics' fixed support", low=2)
    v_min: float = field(-1000.0, "c51: the support's lowest atom (below v_max); a target below it counts as it")
    v_max: float = field(1000.0, "c51: the support's highest atom; a target above it counts as it")
    critic_layer_norm: bool = field(False, "LayerNorm after each hidden layer of the critics (off in the paper)")
    normalize_observations: bool = field(False, "standardise observations by the running mean and variance of all "
                                                "collected ones, per seed (off in the paper; Brax SAC's option)")
    target_noise: float = field(0.2, "TD3 target policy smoothing noise scale", low=0.0)
    target_noise_clip: float = field(0.5, "TD3 clip of the target smoothing noise", low=0.0)
    policy_delay: int = field(2, "TD3 actor and target update delay, in iterations", low=1)
    target_entropy: float = field(0.5, "SAC-t target entropy H̄ (paper: 0.5), of the whole action (log π summed over "
                                       "its dimensions); auto = −|A|/2, from the task's action size (Brax SAC's)")
    alpha_lr: float = field(3e-4, "SAC-t Adam learning rate of log α", low=0.0, low_open=True)
    kl_weight: float = field(0.1, "BRAC α_d, weight of KL(π_θ ‖ π_θ_old) in the actor loss", low=0.0)
    compute_dtype: str = field("float32", "dtype of the networks' matmuls and activations: bfloat16 = mixed "
                                          "precision (parameters, optimiser state, losses and targets stay float32)",
                               choices=("float32", "bfloat16"))
