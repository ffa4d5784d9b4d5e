"""Pure loss functions of APAA and its baselines (rlax style: arrays in, arrays out).

Every function takes arrays of shape [B] (scalars where named), reads no global state and
works under ``jit``, ``vmap`` and ``grad``. Equation numbers refer to the APAA paper
("Deep Reinforcement Learning on Adaptive Pairwise Critic and Asymptotic Actor"); the
project's reading of each equation is docs/algorithm.md.

Names follow rlax: ``*_next`` is the successor state s', ``discount`` is γ·(1 − terminal)
already multiplied, so a time-limit truncation keeps its bootstrap.
"""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp

Array = chex.Array

__all__ = [
    "pairwise_q",
    "asymptotic_k",
    "apaa_target",
    "apaa_critic_loss",
    "apaa_actor_loss",
    "td_critic_loss",
    "twin_critic_loss",
    "ddpg_target",
    "td3_target_action",
    "td3_target",
    "sac_target",
    "deterministic_actor_loss",
    "sac_actor_loss",
    "brac_actor_loss",
    "sac_alpha_loss",
    "gaussian_kl",
    "gaussian_log_prob",
    "categorical_projection",
    "categorical_mean",
    "categorical_target",
    "categorical_twin_target",
    "categorical_cross_entropy",
    "pairwise_probs",
    "pairwise_log_probs",
    "apaa_categorical_target",
    "apaa_categorical_critic_loss",
]

CRITIC_LOSS_MODES = ("joint", "independent")


def pairwise_q(q1: Array, q2: Array, gate: Array) -> Array:
    """Adaptive pairwise critic, Eq. 4 / Eq. 9: (1 − Γ(s))·Q1(s,a) + Γ(s)·Q2(s,a)."""
    chex.assert_equal_shape([q1, q2, gate])
    return (1.0 - gate) * q1 + gate * q2


def asymptotic_k(step: Array, beta: Array) -> Array:
    """Asymptotic variable k_t = 1 − β^t (Section 4.1, Appendix F): rises from 0 towards 1 with t.

    Computed as −expm1(t·log β), which keeps float32 precision while k_t is small; a Python
    float β has its log taken in double precision (float32 cannot hold 1 − 0.9995 exactly).
    """
    step = jnp.asarray(step, jnp.float32)
    log_beta = math.log(beta) if isinstance(beta, (int, float)) else jnp.log(jnp.asarray(beta, jnp.float32))
    return -jnp.expm1(step * log_beta)


def apaa_target(
    reward: Array,
    discount: Array,
    q1_next: Array,
    q2_next: Array,
    gate_next: Array,
    lam_next: Array,
    logp_next: Array,
    k: Array,
    alpha: Array,
) -> Array:
    """Soft pairwise target of Eq. 8.

    y = r + discount·[(1 − Γ'(s'))·Q'1(s',a') + Γ'(s')·Q'2(s',a') − α(Λ'(s') + k_t)·log π'(a'|s')]
    with a' ~ π'(·|s') and the target critics Q'1, Q'2 (docs/algorithm.md#the-critic-loss says why).
    ``k`` and ``alpha`` are scalars.
    """
    chex.assert_rank([reward, discount, q1_next, q2_next, gate_next, lam_next, logp_next], 1)
    chex.assert_rank([k, alpha], 0)
    soft_value = pairwise_q(q1_next, q2_next, gate_next) - alpha * (lam_next + k) * logp_next
    return reward + discount * soft_value


def td_critic_loss(q: Array, target: Array) -> Array:
    """Mean squared TD error ½·(Q(s,a) − sg(y))², the regression of Eq. 7 / Eq. 10."""
    chex.assert_equal_shape([q, target])
    return jnp.mean(0.5 * jnp.square(q - jax.lax.stop_gradient(target)))


def apaa_critic_loss(q1: Array, q2: Array, gate: Array, target: Array, mode: str = "joint") -> Array:
    """Critic loss of Eq. 7 / Eq. 10.

    ``"joint"`` regresses the pairwise Q of Eq. 9 on the target, so both critics are
    updated through the mixture as Eq. 10 writes; Γ(s) is held constant (it belongs to the
    actor). ``"independent"`` regresses Q1 and Q2 each on the target (the prose of §4.1).
    Neither ``gate`` nor ``target`` receives a gradient.
    """
    chex.assert_equal_shape([q1, q2, gate, target])
    if mode == "joint":
        return td_critic_loss(pairwise_q(q1, q2, jax.lax.stop_gradient(gate)), target)
    if mode == "independent":
        return td_critic_loss(q1, target) + td_critic_loss(q2, target)
    raise ValueError(f"critic_loss mode must be one of {CRITIC_LOSS_MODES}, got {mode!r}")


def apaa_actor_loss(q1: Array, q2: Array, gate: Array, lam: Array, logp: Array, k: Array, alpha: Array) -> Array:
    """Negated actor objective J of Eq. 11: −mean[Q_Γ(s,a) − α(Λ(s) + k_t)·log π(a|s)].

    Its gradients give Eq. 12 (pathwise, through a and log π), Eq. 13
    (∂J/∂Λ = −α·log π) and Eq. 14 (∂J/∂Γ = Q2 − Q1).
    """
    chex.assert_equal_shape([q1, q2, gate, lam, logp])
    chex.assert_rank([k, alpha], 0)
    return -jnp.mean(pairwise_q(q1, q2, gate) - alpha * (lam + k) * logp)


# --------------------------------------------------------------------------- baselines (docs/algorithm.md#baselines)


def twin_critic_loss(q1: Array, q2: Array, target: Array) -> Array:
    """Twin-critic regression of TD3 / SAC: ½(Q1 − sg(y))² + ½(Q2 − sg(y))², each averaged over the batch.

    Both critics regress on the same target (Fujimoto et al. 2018, Algorithm 1; Haarnoja et al. 2018, Eq. 5).
    """
    return td_critic_loss(q1, target) + td_critic_loss(q2, target)


def ddpg_target(reward: Array, discount: Array, q_next: Array) -> Array:
    """DDPG target y = r + discount·Q'(s', π'(s')) (Lillicrap et al. 2015, Algorithm 1)."""
    chex.assert_rank([reward, discount, q_next], 1)
    chex.assert_equal_shape([reward, discount, q_next])
    return reward + discount * q_next


def td3_target_action(action_next: Array, noise: Array, noise_clip: Array) -> Array:
    """TD3 target policy smoothing ã' = clip(π'(s') + clip(ε, −c, c), −1, 1) (Fujimoto et al. 2018, Eq. 15).

    ``action_next`` is π'(s') [..., A]; ``noise`` is ε ~ N(0, σ̃²) already drawn and scaled, of the
    same shape; ``noise_clip`` is the scalar c. Actions are bounded in [−1, 1].
    """
    chex.assert_equal_shape([action_next, noise])
    chex.assert_rank(noise_clip, 0)
    return jnp.clip(action_next + jnp.clip(noise, -noise_clip, noise_clip), -1.0, 1.0)


def td3_target(reward: Array, discount: Array, q1_next: Array, q2_next: Array) -> Array:
    """TD3 clipped double-Q target y = r + discount·min(Q'1, Q'2)(s', ã') (Fujimoto et al. 2018, Eq. 10),
    ã' the smoothed target action of ``td3_target_action``."""
    chex.assert_equal_shape([q1_next, q2_next])
    return ddpg_target(reward, discount, jnp.minimum(q1_next, q2_next))


def sac_target(reward: Array, discount: Array, q1_next: Array, q2_next: Array, logp_next: Array, alpha: Array) -> Array:
    """SAC soft target y = r + discount·[min(Q'1, Q'2)(s',a') − α·log π(a'|s')], a' ~ π(·|s'), α a scalar
    (Haarnoja et al. 2018b, Eq. 3 with the clipped double-Q of §5)."""
    chex.assert_equal_shape([q1_next, q2_next, logp_next])
    chex.assert_rank(alpha, 0)
    return ddpg_target(reward, discount, jnp.minimum(q1_next, q2_next) - alpha * logp_next)


def deterministic_actor_loss(q: Array) -> Array:
    """DDPG / TD3 actor loss −mean Q(s, π(s)) (Silver et al. 2014 deterministic policy gradient; TD3 uses Q1)."""
    chex.assert_rank(q, 1)
    return -jnp.mean(q)


def sac_actor_loss(q: Array, logp: Array, alpha: Array) -> Array:
    """SAC actor loss mean[α·log π(a|s) − Q(s,a)], a reparameterised, Q = min(Q1, Q2)
    (Haarnoja et al. 2018b, Eq. 7)."""
    chex.assert_rank([q, logp], 1)
    chex.assert_equal_shape([q, logp])
    chex.assert_rank(alpha, 0)
    return jnp.mean(alpha * logp - q)


def brac_actor_loss(q: Array, logp: Array, alpha: Array, kl: Array, kl_weight: Array) -> Array:
    """BRAC-style regularised SAC actor loss: ``sac_actor_loss`` + α_d·mean KL(π_θ(·|s) ‖ π_θ_old(·|s)).

    docs/algorithm.md#baselines (the APAA paper's BRAC baseline, after Wu et al. 2019's policy regularisation);
    ``kl`` [B] is per-state, e.g. from ``gaussian_kl``; ``kl_weight`` is the scalar α_d.
    """
    chex.assert_equal_shape([q, kl])
    chex.assert_rank(kl_weight, 0)
    return sac_actor_loss(q, logp, alpha) + kl_weight * jnp.mean(kl)


def sac_alpha_loss(log_alpha: Array, logp: Array, target_entropy: Array) -> Array:
    """SAC-t temperature loss −mean[log α·sg(log π + H̄)] (Haarnoja et al. 2018b, Eq. 18, in log α).

    Gradient descent on log α raises α when the policy entropy −log π falls below the
    target H̄ and lowers it when the entropy is above.
    """
    chex.assert_rank(logp, 1)
    chex.assert_rank([log_alpha, target_entropy], 0)
    return -jnp.mean(log_alpha * jax.lax.stop_gradient(logp + target_entropy))


def gaussian_log_prob(x: Array, mean: Array, scale: Array) -> Array:
    """Log-density of a diagonal Gaussian, summed over the last axis: [..., A] -> [...]."""
    chex.assert_equal_shape([x, mean, scale])
    z = (x - mean) / scale
    return jnp.sum(-0.5 * jnp.square(z) - jnp.log(scale) - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def gaussian_kl(mean_p: Array, scale_p: Array, mean_q: Array, scale_q: Array) -> Array:
    """Closed-form KL(N(μp, σp) ‖ N(μq, σq)) of diagonal Gaussians, summed over the last axis.

    KL = Σ [log σq/σp + (σp² + (μp − μq)²) / (2σq²) − ½]; used by BRAC's policy regulariser.
    KL is invariant under a shared bijection, so for the tanh-squashed head the KL of the
    pre-tanh Gaussians is the KL of the squashed policies.
    """
    chex.assert_equal_shape([mean_p, scale_p, mean_q, scale_q])
    var_ratio = jnp.square(scale_p / scale_q)
    mean_term = jnp.square((mean_p - mean_q) / scale_q)
    return jnp.sum(0.5 * (var_ratio + mean_term - 1.0) - jnp.log(scale_p / scale_q), axis=-1)


# --------------------------------------------------------------------------- the distributional critic (c51)
# docs/algorithm.md#the-distributional-critic. A categorical critic's distribution is ``probs`` [B, K] on the
# fixed support z [K] (evenly spaced from z_0 = v_min to z_{K−1} = v_max); its value is the mean Σ_j p_j·z_j.


def categorical_projection(atoms: Array, probs: Array, support: Array) -> Array:
    """C51's projection Φ (Bellemare et al. 2017, Eq. 7 and Algorithm 1) of the distribution with
    probabilities ``probs`` [B, N] at ``atoms`` [B, N] onto the fixed, evenly spaced ``support`` z [K]:

        (Φp)_j = Σ_n clip(1 − |clip(x_n, z_0, z_{K−1}) − z_j| / Δz, 0, 1)·p_n,   Δz = (z_{K−1} − z_0)/(K − 1)

    An atom between z_j and z_{j+1} splits its mass between them in proportion to its nearness; one
    on z_j gives it all to z_j; one outside the support counts as the end atom it lies beyond. The
    total mass is kept. Each atom adds to its two neighbours (a scatter-add of 2·B·N terms, as
    Algorithm 1 and FastTD3 compute it), not to all K. Returns [B, K].
    """
    chex.assert_rank([atoms, probs], 2)
    chex.assert_equal_shape([atoms, probs])
    chex.assert_rank(support, 1)
    num_atoms = support.shape[0]
    v_min, v_max = support[0], support[-1]
    b = (jnp.clip(atoms, v_min, v_max) - v_min) / ((v_max - v_min) / (num_atoms - 1))  # in [0, K − 1]
    lower = jnp.clip(jnp.floor(b), 0, num_atoms - 2)  # the neighbours z_l, z_{l+1}; b = K − 1 is z_{K−2}'s far end
    upper_share = b - lower  # in [0, 1]
    rows = jnp.arange(atoms.shape[0])[:, None]
    lower = lower.astype(jnp.int32)
    projected = jnp.zeros((atoms.shape[0], num_atoms), probs.dtype)
    projected = projected.at[rows, lower].add(probs * (1.0 - upper_share))
    return projected.at[rows, lower + 1].add(probs * upper_share)


def categorical_mean(probs: Array, support: Array) -> Array:
    """The value of a categorical critic, its distribution's mean Σ_j p_j·z_j: [..., K] -> [...]."""
    chex.assert_rank(support, 1)
    return jnp.sum(probs * support, axis=-1)


def categorical_target(reward: Array, discount: Array, probs_next: Array, support: Array, bonus_next: Array) -> Array:
    """The distributional target Φ(r + discount·(z + b')) of C51 (Bellemare et al. 2017, Algorithm 1):
    the next distribution ``probs_next`` [B, K] on ``support``, its atoms moved by the Bellman operator and
    projected (``categorical_projection``); ``bonus_next`` [B] is the soft value's entropy term added to
    every atom (SAC's −α·log π(a'|s'); 0 without one). Its mean is the scalar target's, where no atom is
    clipped. Returns [B, K]."""
    chex.assert_rank([reward, discount, bonus_next], 1)
    chex.assert_equal_shape([reward, discount, bonus_next])
    atoms = reward[:, None] + discount[:, None] * (support[None, :] + bonus_next[:, None])
    return categorical_projection(atoms, probs_next, support)


def categorical_twin_target(reward: Array, discount: Array, probs1_next: Array, probs2_next: Array, support: Array,
                            bonus_next: Array) -> Array:
    """The clipped double-Q rule for two categorical target critics: of the two projected targets
    (``categorical_target``), per sample the one whose mean is smaller (the first on a tie), as FastTD3
    does (Seo et al. 2025). Returns [B, K]."""
    chex.assert_equal_shape([probs1_next, probs2_next])
    target1 = categorical_target(reward, discount, probs1_next, support, bonus_next)
    target2 = categorical_target(reward, discount, probs2_next, support, bonus_next)
    first = categorical_mean(target1, support) <= categorical_mean(target2, support)
    return jnp.where(first[:, None], target1, target2)


def categorical_cross_entropy(log_probs: Array, target: Array) -> Array:
    """The distributional critic loss mean_B[−Σ_j sg(target_j)·log p_j] (C51's KL to the projected target
    up to the target's own entropy); ``log_probs`` and ``target`` [B, K]. ``target`` receives no gradient."""
    chex.assert_rank(log_probs, 2)
    chex.assert_equal_shape([log_probs, target])
    return -jnp.mean(jnp.sum(jax.lax.stop_gradient(target) * log_probs, axis=-1))


def pairwise_probs(probs1: Array, probs2: Array, gate: Array) -> Array:
    """The pairwise categorical critic: Γ mixes the two critics' probabilities, (1 − Γ(s))·p1 + Γ(s)·p2, so
    its mean is Eq. 9's Q_Γ = (1 − Γ)·Q1 + Γ·Q2 (the mean is linear); ``probs`` [B, K], ``gate`` [B]."""
    chex.assert_equal_shape([probs1, probs2])
    chex.assert_rank(gate, 1)
    return (1.0 - gate)[:, None] * probs1 + gate[:, None] * probs2


def pairwise_log_probs(log_probs1: Array, log_probs2: Array, gate: Array) -> Array:
    """log of ``pairwise_probs`` from the critics' log-probabilities, computed stably:
    log((1 − Γ)·p1 + Γ·p2) = logaddexp(log(1 − Γ) + log p1, log Γ + log p2)."""
    chex.assert_equal_shape([log_probs1, log_probs2])
    chex.assert_rank(gate, 1)
    return jnp.logaddexp(jnp.log1p(-gate)[:, None] + log_probs1, jnp.log(gate)[:, None] + log_probs2)


def apaa_categorical_target(reward: Array, discount: Array, probs1_next: Array, probs2_next: Array, gate_next: Array,
                            lam_next: Array, logp_next: Array, k: Array, alpha: Array, support: Array) -> Array:
    """Eq. 8 for the pairwise categorical critic: the target critics' mixture at (s', a') by Γ'(s')
    (``pairwise_probs``), its atoms r + discount·(z − α(Λ'(s') + k_t)·log π'(a'|s')) projected onto the
    support (``categorical_target``). Its mean is ``apaa_target``'s y where no atom is clipped.
    ``k`` and ``alpha`` are scalars; returns [B, K]."""
    chex.assert_rank([k, alpha], 0)
    chex.assert_equal_shape([gate_next, lam_next, logp_next])
    bonus_next = -alpha * (lam_next + k) * logp_next
    mixture_next = pairwise_probs(probs1_next, probs2_next, gate_next)
    return categorical_target(reward, discount, mixture_next, support, bonus_next)


def apaa_categorical_critic_loss(logits1: Array, logits2: Array, gate: Array, target: Array,
                                 mode: str = "joint") -> Array:
    """The critic loss of Eq. 7 / Eq. 10 for the pairwise categorical critic, from the critics' logits [B, K].

    ``"joint"``: the cross entropy of the mixture (1 − Γ)·p1 + Γ·p2 (``pairwise_probs``) against the
    target, so both critics learn through the mixture as Eq. 10 writes; Γ(s) held constant.
    ``"independent"``: each critic's own distribution against the target, the two cross entropies summed.
    Neither ``gate`` nor ``target`` receives a gradient.
    """
    log_probs1, log_probs2 = jax.nn.log_softmax(logits1), jax.nn.log_softmax(logits2)
    if mode == "joint":
        mixture = pairwise_log_probs(log_probs1, log_probs2, jax.lax.stop_gradient(gate))
        return categorical_cross_entropy(mixture, target)
    if mode == "independent":
        return categorical_cross_entropy(log_probs1, target) + categorical_cross_entropy(log_probs2, target)
    raise ValueError(f"critic_loss mode must be one of {CRITIC_LOSS_MODES}, got {mode!r}")
