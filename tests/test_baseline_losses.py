"""The baselines' pure losses (docs/algorithm.md#baselines) against values worked by hand, under jit and vmap."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized

from apaa_jax.core import losses

Q1 = jnp.array([1.0, 2.0, -1.0])
Q2 = jnp.array([3.0, 0.0, 1.0])
REWARD = jnp.array([1.0, 0.0, 2.0])
DISCOUNT = jnp.array([0.9, 0.0, 0.5])  # the second transition is terminal
Q1_NEXT = jnp.array([2.0, 5.0, -2.0])
Q2_NEXT = jnp.array([3.0, 4.0, -1.0])
LOGP = jnp.array([-2.0, 1.0, 0.0])


class TargetsTest(parameterized.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_ddpg_target_by_hand(self):
        # [1 + 0.9*2, 0 + 0*5, 2 + 0.5*(-2)]
        y = self.variant(losses.ddpg_target)(REWARD, DISCOUNT, Q1_NEXT)
        np.testing.assert_allclose(y, [2.8, 0.0, 1.0], rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_td3_target_takes_the_min_of_the_twins(self):
        # min = [2, 4, -2] -> [1 + 1.8, 0, 2 - 1]
        y = self.variant(losses.td3_target)(REWARD, DISCOUNT, Q1_NEXT, Q2_NEXT)
        np.testing.assert_allclose(y, [2.8, 0.0, 1.0], rtol=1e-6)
        y_swapped = self.variant(losses.td3_target)(REWARD, DISCOUNT, Q2_NEXT, Q1_NEXT)
        np.testing.assert_allclose(y_swapped, y)

    @chex.variants(with_jit=True, without_jit=True)
    def test_td3_target_action_clips_noise_then_action(self):
        action = jnp.array([[0.9, -0.2], [0.0, 0.5]])
        noise = jnp.array([[0.3, -0.7], [-0.1, 0.6]])
        # noise clipped to ±0.5: [[0.3, -0.5], [-0.1, 0.5]]; sums [[1.2, -0.7], [-0.1, 1.0]]; then clip to ±1
        out = self.variant(losses.td3_target_action)(action, noise, jnp.float32(0.5))
        np.testing.assert_allclose(out, [[1.0, -0.7], [-0.1, 1.0]], rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_sac_target_by_hand(self):
        logp_next = jnp.array([-1.0, 0.5, 2.0])
        # soft value: min - 0.1*logp = [2.1, 3.95, -2.2]; y = [1 + 0.9*2.1, 0, 2 + 0.5*(-2.2)]
        y = self.variant(losses.sac_target)(REWARD, DISCOUNT, Q1_NEXT, Q2_NEXT, logp_next, jnp.float32(0.1))
        np.testing.assert_allclose(y, [2.89, 0.0, 0.9], rtol=1e-6)

    def test_sac_target_with_zero_alpha_is_td3_target(self):
        y = losses.sac_target(REWARD, DISCOUNT, Q1_NEXT, Q2_NEXT, LOGP, jnp.float32(0.0))
        np.testing.assert_allclose(y, losses.td3_target(REWARD, DISCOUNT, Q1_NEXT, Q2_NEXT))

    def test_shape_mismatch_is_caught(self):
        with pytest.raises(AssertionError):
            losses.ddpg_target(REWARD, DISCOUNT, Q1_NEXT[:2])
        with pytest.raises(AssertionError):
            losses.td3_target_action(jnp.zeros((2, 2)), jnp.zeros((2, 1)), jnp.float32(0.5))


class BaselineLossesTest(parameterized.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_twin_critic_loss_by_hand(self):
        target = jnp.array([1.0, 3.0, 0.0])
        # q1 errors [0, -1, -1] -> 0.5*mean([0,1,1]) = 1/3 ; q2 errors [2, -3, 1] -> 0.5*mean([4,9,1]) = 7/3
        np.testing.assert_allclose(self.variant(losses.twin_critic_loss)(Q1, Q2, target), 8.0 / 3.0, rtol=1e-6)

    def test_twin_critic_loss_gradients(self):
        target = jnp.array([1.0, 3.0, 0.0])
        g1, g2, gt = jax.grad(losses.twin_critic_loss, argnums=(0, 1, 2))(Q1, Q2, target)
        np.testing.assert_allclose(g1, (Q1 - target) / 3, rtol=1e-6)
        np.testing.assert_allclose(g2, (Q2 - target) / 3, rtol=1e-6)
        np.testing.assert_array_equal(gt, 0.0)  # the target is held constant

    @chex.variants(with_jit=True, without_jit=True)
    def test_deterministic_actor_loss_by_hand(self):
        np.testing.assert_allclose(self.variant(losses.deterministic_actor_loss)(Q1), -2.0 / 3.0, rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_sac_actor_loss_by_hand(self):
        # mean(0.5*[-2, 1, 0] - [1, 2, -1]) = mean([-2, -1.5, 1]) = -2.5/3
        loss = self.variant(losses.sac_actor_loss)(Q1, LOGP, jnp.float32(0.5))
        np.testing.assert_allclose(loss, -2.5 / 3.0, rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_brac_actor_loss_by_hand(self):
        kl = jnp.array([0.2, 0.4, 0.0])
        # SAC part -2.5/3, plus 0.5 * mean([0.2, 0.4, 0]) = 0.1
        loss = self.variant(losses.brac_actor_loss)(Q1, LOGP, jnp.float32(0.5), kl, jnp.float32(0.5))
        np.testing.assert_allclose(loss, -2.5 / 3.0 + 0.1, rtol=1e-6)
        no_kl = self.variant(losses.brac_actor_loss)(Q1, LOGP, jnp.float32(0.5), kl, jnp.float32(0.0))
        np.testing.assert_allclose(no_kl, losses.sac_actor_loss(Q1, LOGP, jnp.float32(0.5)), rtol=1e-7)

    @chex.variants(with_jit=True, without_jit=True)
    def test_sac_alpha_loss_by_hand(self):
        log_alpha = jnp.float32(math.log(0.5))
        # -mean(log 0.5 * ([-2, 1, 0] + 0.5)) = -log(0.5) * 0.5 / 3
        loss = self.variant(losses.sac_alpha_loss)(log_alpha, LOGP, jnp.float32(0.5))
        np.testing.assert_allclose(loss, -math.log(0.5) * 0.5 / 3.0, rtol=1e-6)

    def test_sac_alpha_loss_gradient_direction(self):
        grad = jax.grad(losses.sac_alpha_loss)
        log_alpha = jnp.float32(0.0)
        # entropy estimate -mean(logp) = 1/3: below a target of 0.5 -> negative gradient, descent raises α
        np.testing.assert_allclose(grad(log_alpha, LOGP, jnp.float32(0.5)), -0.5 / 3.0, rtol=1e-6)
        # below a target of -1 -> entropy above it -> positive gradient, descent lowers α
        assert grad(log_alpha, LOGP, jnp.float32(-1.0)) > 0
        # log π receives no gradient from the temperature loss
        np.testing.assert_array_equal(jax.grad(losses.sac_alpha_loss, argnums=1)(log_alpha, LOGP, jnp.float32(0.5)), 0)

    def test_vmap_over_a_leading_axis_equals_separate_calls(self):
        keys = jax.random.split(jax.random.PRNGKey(0), 6)
        q1, q2, qn1, qn2, logp, target = (jax.random.normal(k, (4, 5)) for k in keys)
        r, d = jnp.ones((4, 5)), jnp.full((4, 5), 0.9)
        alpha = jnp.array([0.1, 0.2, 0.3, 0.4])
        batched = dict(
            sac_target=jax.vmap(losses.sac_target)(r, d, qn1, qn2, logp, alpha),
            twin=jax.vmap(losses.twin_critic_loss)(q1, q2, target),
            actor=jax.vmap(losses.sac_actor_loss)(q1, logp, alpha),
            temp=jax.vmap(losses.sac_alpha_loss)(jnp.log(alpha), logp, alpha),
        )
        for i in range(4):
            np.testing.assert_allclose(batched["sac_target"][i],
                                       losses.sac_target(r[i], d[i], qn1[i], qn2[i], logp[i], alpha[i]), rtol=1e-6)
            np.testing.assert_allclose(batched["twin"][i], losses.twin_critic_loss(q1[i], q2[i], target[i]), rtol=1e-6)
            np.testing.assert_allclose(batched["actor"][i], losses.sac_actor_loss(q1[i], logp[i], alpha[i]), rtol=1e-6)
            np.testing.assert_allclose(batched["temp"][i], losses.sac_alpha_loss(jnp.log(alpha[i]), logp[i], alpha[i]),
                                       rtol=1e-6)


class GaussianKLTest(parameterized.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_by_hand(self):
        # dim 1: p = N(0, 1), q = N(1, 2): log 2 + (1 + 1)/(2*4) - 1/2 ; dim 2: p = q -> 0
        kl = self.variant(losses.gaussian_kl)(jnp.array([[0.0, 0.5]]), jnp.array([[1.0, 0.5]]),
                                               jnp.array([[1.0, 0.5]]), jnp.array([[2.0, 0.5]]))
        np.testing.assert_allclose(kl, [math.log(2.0) + 0.25 - 0.5], rtol=1e-6)

    def test_kl_of_a_distribution_with_itself_is_zero_with_zero_gradient(self):
        mean = jax.random.normal(jax.random.PRNGKey(0), (8, 3))
        scale = jnp.exp(jax.random.normal(jax.random.PRNGKey(1), (8, 3)))
        np.testing.assert_array_equal(losses.gaussian_kl(mean, scale, mean, scale), 0.0)
        g_mean, g_scale = jax.grad(lambda m, s: jnp.sum(losses.gaussian_kl(m, s, mean, scale)), argnums=(0, 1))(
            mean, scale)
        np.testing.assert_allclose(g_mean, 0.0, atol=1e-6)
        np.testing.assert_allclose(g_scale, 0.0, atol=1e-6)

    def test_matches_a_monte_carlo_estimate(self):
        k = jax.random.split(jax.random.PRNGKey(2), 5)
        mean_p, mean_q = jax.random.normal(k[0], (3,)), jax.random.normal(k[1], (3,))
        scale_p = jnp.exp(0.5 * jax.random.normal(k[2], (3,)))
        scale_q = jnp.exp(0.5 * jax.random.normal(k[3], (3,)))
        n = 1_000_000
        x = mean_p + scale_p * jax.random.normal(k[4], (n, 3))
        ratio = (losses.gaussian_log_prob(x, jnp.broadcast_to(mean_p, x.shape), jnp.broadcast_to(scale_p, x.shape))
                 - losses.gaussian_log_prob(x, jnp.broadcast_to(mean_q, x.shape), jnp.broadcast_to(scale_q, x.shape)))
        estimate, stderr = float(jnp.mean(ratio)), float(jnp.std(ratio)) / math.sqrt(n)
        exact = float(losses.gaussian_kl(mean_p, scale_p, mean_q, scale_q))
        assert exact > 0.1  # a non-trivial pair
        assert abs(estimate - exact) < 5 * stderr + 1e-4, (estimate, exact, stderr)

    def test_is_non_negative_and_asymmetric(self):
        k = jax.random.split(jax.random.PRNGKey(3), 4)
        args = [jax.random.normal(k[0], (64, 2)), jnp.exp(jax.random.normal(k[1], (64, 2))),
                jax.random.normal(k[2], (64, 2)), jnp.exp(jax.random.normal(k[3], (64, 2)))]
        kl = losses.gaussian_kl(*args)
        assert kl.shape == (64,) and np.all(kl >= 0)
        reverse = losses.gaussian_kl(args[2], args[3], args[0], args[1])
        assert not np.allclose(kl, reverse)
