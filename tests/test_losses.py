"""The pure functions of docs/algorithm.md#the-pure-functions and the baselines' losses, against values worked by
hand."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized

from apaa_jax.core import losses

Q1 = jnp.array([1.0, 2.0, -1.0])
Q2 = jnp.array([3.0, 0.0, 1.0])
GATE = jnp.array([0.25, 0.5, 1.0])


class PairwiseTest(parameterized.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_pairwise_q_by_hand(self):
        # 0.75*1 + 0.25*3 = 1.5 ; 0.5*2 + 0.5*0 = 1 ; 0*(-1) + 1*1 = 1
        np.testing.assert_allclose(self.variant(losses.pairwise_q)(Q1, Q2, GATE), [1.5, 1.0, 1.0])

    @chex.variants(with_jit=True, without_jit=True)
    def test_asymptotic_k(self):
        k = self.variant(losses.asymptotic_k)(jnp.array([0, 1, 2, 1000]), 0.5)
        np.testing.assert_allclose(k, [0.0, 0.5, 0.75, 1.0])

    @chex.variants(with_jit=True, without_jit=True)
    def test_apaa_target_by_hand(self):
        reward = jnp.array([1.0, 0.0])
        discount = jnp.array([0.9, 0.0])  # the second is terminal
        q1n, q2n = jnp.array([2.0, 5.0]), jnp.array([4.0, 5.0])
        gate_n, lam_n, logp_n = jnp.array([0.5, 0.5]), jnp.array([0.2, 0.2]), jnp.array([-1.0, -1.0])
        y = self.variant(losses.apaa_target)(reward, discount, q1n, q2n, gate_n, lam_n, logp_n,
                                              jnp.float32(0.3), jnp.float32(0.1))
        # soft value: 0.5*2 + 0.5*4 - 0.1*(0.2+0.3)*(-1) = 3.05 ; y = 1 + 0.9*3.05 = 3.745
        np.testing.assert_allclose(y, [3.745, 0.0], rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_critic_loss_joint_by_hand(self):
        target = jnp.array([1.0, 3.0, 0.0])
        # pairwise Q = [1.5, 1, 1]; errors [0.5, -2, 1]; mean(0.5*[0.25, 4, 1]) = 0.875
        loss = self.variant(lambda *a: losses.apaa_critic_loss(*a, mode="joint"))(Q1, Q2, GATE, target)
        np.testing.assert_allclose(loss, 0.875, rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_critic_loss_independent_by_hand(self):
        target = jnp.array([1.0, 3.0, 0.0])
        # q1 errors [0, -1, -1] -> 0.5*mean([0,1,1]) = 1/3 ; q2 errors [2, -3, 1] -> 0.5*mean([4,9,1]) = 7/3
        loss = self.variant(lambda *a: losses.apaa_critic_loss(*a, mode="independent"))(Q1, Q2, GATE, target)
        np.testing.assert_allclose(loss, 8.0 / 3.0, rtol=1e-6)

    def test_critic_loss_rejects_unknown_mode(self):
        with pytest.raises(ValueError, match="critic_loss"):
            losses.apaa_critic_loss(Q1, Q2, GATE, Q1, mode="mean")

    @chex.variants(with_jit=True, without_jit=True)
    def test_actor_loss_by_hand(self):
        lam, logp = jnp.array([0.5, 0.0, 1.0]), jnp.array([-2.0, 1.0, 0.0])
        # J = pairwise - 0.1*(lam+0.5)*logp = [1.5+0.2, 1-0.05, 1-0] ; loss = -mean = -(1.7+0.95+1)/3
        loss = self.variant(losses.apaa_actor_loss)(Q1, Q2, GATE, lam, logp, jnp.float32(0.5), jnp.float32(0.1))
        np.testing.assert_allclose(loss, -(1.7 + 0.95 + 1.0) / 3, rtol=1e-6)


class GradientTest(parameterized.TestCase):
    """The gradients the paper states (Eq. 13, Eq. 14) and what the critic loss must not touch."""

    def setUp(self):
        super().setUp()
        self.lam = jnp.array([0.5, 0.1, 0.9])
        self.logp = jnp.array([-2.0, 1.0, 0.3])
        self.k, self.alpha = jnp.float32(0.4), jnp.float32(0.1)

    def test_actor_loss_grad_wrt_lam_is_alpha_logp_over_b(self):
        g = jax.grad(losses.apaa_actor_loss, argnums=3)(Q1, Q2, GATE, self.lam, self.logp, self.k, self.alpha)
        np.testing.assert_allclose(g, self.alpha * self.logp / 3, rtol=1e-6)

    def test_actor_loss_grad_wrt_gate_is_minus_q_gap_over_b(self):
        g = jax.grad(losses.apaa_actor_loss, argnums=2)(Q1, Q2, GATE, self.lam, self.logp, self.k, self.alpha)
        np.testing.assert_allclose(g, -(Q2 - Q1) / 3, rtol=1e-6)

    @parameterized.parameters("joint", "independent")
    def test_critic_loss_sends_no_gradient_to_gate_or_target(self, mode):
        target = jnp.array([1.0, 3.0, 0.0])
        g_gate, g_target = jax.grad(lambda g, t: losses.apaa_critic_loss(Q1, Q2, g, t, mode), argnums=(0, 1))(
            GATE, target)
        np.testing.assert_array_equal(g_gate, 0.0)
        np.testing.assert_array_equal(g_target, 0.0)

    def test_joint_critic_gradient_flows_through_the_mixture(self):
        # Eq. 10: dL/dQ1 = (1-Γ)(Q - y)/B, dL/dQ2 = Γ(Q - y)/B
        target = jnp.array([1.0, 3.0, 0.0])
        err = losses.pairwise_q(Q1, Q2, GATE) - target
        g1, g2 = jax.grad(lambda a, b: losses.apaa_critic_loss(a, b, GATE, target), argnums=(0, 1))(Q1, Q2)
        np.testing.assert_allclose(g1, (1 - GATE) * err / 3, rtol=1e-6)
        np.testing.assert_allclose(g2, GATE * err / 3, rtol=1e-6)


class VmapTest(parameterized.TestCase):
    def test_vmap_over_a_leading_axis_equals_separate_calls(self):
        key = jax.random.PRNGKey(0)
        args = [jax.random.normal(k, (4, 5)) for k in jax.random.split(key, 5)]
        q1, q2, target, lam, logp = args
        gate = jax.nn.sigmoid(q1)
        k, alpha = jnp.full((4,), 0.3), jnp.full((4,), 0.1)
        batched = jax.vmap(losses.apaa_actor_loss)(q1, q2, gate, lam, logp, k, alpha)
        batched_c = jax.vmap(losses.apaa_critic_loss)(q1, q2, gate, target)
        for i in range(4):
            np.testing.assert_allclose(batched[i], losses.apaa_actor_loss(q1[i], q2[i], gate[i], lam[i], logp[i],
                                                                          k[i], alpha[i]), rtol=1e-6)
            np.testing.assert_allclose(batched_c[i], losses.apaa_critic_loss(q1[i], q2[i], gate[i], target[i]),
                                       rtol=1e-6)

    def test_shape_mismatch_is_caught(self):
        with pytest.raises(AssertionError):
            losses.pairwise_q(Q1, Q2[:2], GATE)


class GaussianTest(parameterized.TestCase):
    def test_log_prob_by_hand(self):
        # N(0,1) at 0 in one dim: -0.5 log(2π); at x=1, scale 2, mean 0: -1/8 - log 2 - 0.5 log 2π
        lp = losses.gaussian_log_prob(jnp.array([[0.0, 1.0]]), jnp.zeros((1, 2)), jnp.array([[1.0, 2.0]]))
        np.testing.assert_allclose(lp, [-np.log(2 * np.pi) - 0.125 - np.log(2.0)], rtol=1e-6)
