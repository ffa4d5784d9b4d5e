"""The distributional critic (``agent.critic=c51``; docs/algorithm.md#the-distributional-critic): C51's projection
and the pairwise mixture against values worked by hand, Eq. 9 and Eq. 14 for the mixture, the keys and their
refusals, learning on the pendulum, and an exact resume."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized
from conftest import LEARN, LEARNED_RETURN, median_final_return
from test_checkpoint import ARGS, assert_resumed_epoch_is_the_uninterrupted_one, assert_same_arrays

from apaa_jax.core import losses
from apaa_jax.agents import algorithm, get_agent
from apaa_jax.agents.apaa import _nets as apaa_nets
from apaa_jax.agents.common import critic_values
from apaa_jax.config import ConfigError, build_config, describe_fields
from apaa_jax.core.testing import random_transitions

Z = jnp.array([0.0, 1.0, 2.0, 3.0, 4.0])  # Δz = 1
FINE = jnp.array([-1.0, -0.5, 0.0, 0.5, 1.0])  # Δz = 0.5


class ProjectionTest(parameterized.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_projection_by_hand(self):
        atoms = jnp.array([[0.5, 2.0, 3.25],     # between atoms, on an atom, between atoms
                           [-3.0, 4.0, 7.0]])    # below the support, on its last atom, above it
        probs = jnp.array([[0.2, 0.3, 0.5], [0.25, 0.25, 0.5]])
        got = self.variant(losses.categorical_projection)(atoms, probs, Z)
        # row 0: 0.5 splits 0.2 as 0.1 | 0.1 on z0, z1; 2.0 puts 0.3 on z2; 3.25 splits 0.5 as 0.375 | 0.125 on z3, z4
        # row 1: -3 counts as z0, 7 as z4
        np.testing.assert_allclose(got, [[0.1, 0.1, 0.3, 0.375, 0.125], [0.25, 0.0, 0.0, 0.0, 0.75]], atol=1e-7)

    @chex.variants(with_jit=True, without_jit=True)
    @parameterized.parameters(dict(reward=0.25, bonus=0.0), dict(reward=0.0, bonus=0.5))
    def test_target_by_hand(self, reward, bonus):
        # atoms r + 0.5·(z + b) = [-0.25, 0, 0.25, 0.5, 0.75] either way: the first and third fall halfway between
        # two atoms, the second and fourth on one; the last carries no mass
        probs = jnp.array([[0.1, 0.2, 0.3, 0.4, 0.0]])
        fn = self.variant(losses.categorical_target)
        got = fn(jnp.array([reward]), jnp.array([0.5]), probs, FINE, jnp.array([bonus]))
        np.testing.assert_allclose(got, [[0.0, 0.05, 0.4, 0.55, 0.0]], atol=1e-7)
        # its mean is the scalar target r + 0.5·(mean + b) = 0.25 (nothing clipped)
        np.testing.assert_allclose(losses.categorical_mean(got, FINE), [0.25], atol=1e-7)

    def test_a_terminal_puts_all_mass_on_the_reward(self):
        got = losses.categorical_target(jnp.array([0.25]), jnp.array([0.0]), jnp.full((1, 5), 0.2), FINE,
                                        jnp.array([3.0]))
        np.testing.assert_allclose(got, [[0.0, 0.0, 0.5, 0.5, 0.0]], atol=1e-7)

    @chex.variants(with_jit=True, without_jit=True)
    def test_twin_target_takes_the_distribution_of_smaller_mean_per_sample(self):
        p1 = jax.nn.one_hot(jnp.array([1, 3]), 5)  # means 1 and 3
        p2 = jax.nn.one_hot(jnp.array([2, 2]), 5)  # means 2 and 2
        zero = jnp.zeros(2)
        got = self.variant(losses.categorical_twin_target)(zero, jnp.ones(2), p1, p2, Z, zero)
        np.testing.assert_allclose(got, [p1[0], p2[1]])

    def test_projection_keeps_the_mass_and_vmaps(self):
        k1, k2 = jax.random.split(jax.random.PRNGKey(0))
        atoms = 6.0 * jax.random.normal(k1, (3, 4, 5))
        probs = jax.nn.softmax(jax.random.normal(k2, (3, 4, 5)))
        got = jax.vmap(losses.categorical_projection, in_axes=(0, 0, None))(atoms, probs, Z)
        np.testing.assert_allclose(got.sum(-1), 1.0, rtol=1e-6)
        np.testing.assert_allclose(got[1], losses.categorical_projection(atoms[1], probs[1], Z), rtol=1e-6)


# --------------------------------------------------------------------------- the pairwise mixture


def _logits(seed, batch=4, atoms=5):
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
    return (jax.random.normal(k1, (batch, atoms)), jax.random.normal(k2, (batch, atoms)),
            jax.random.uniform(k3, (batch,), minval=0.05, maxval=0.95))


def test_the_mixtures_mean_is_eq_9s_q():
    logits1, logits2, gate = _logits(1)
    p1, p2 = jax.nn.softmax(logits1), jax.nn.softmax(logits2)
    q1, q2 = losses.categorical_mean(p1, Z), losses.categorical_mean(p2, Z)
    np.testing.assert_allclose(losses.categorical_mean(losses.pairwise_probs(p1, p2, gate), Z),
                               losses.pairwise_q(q1, q2, gate), rtol=1e-6)
    np.testing.assert_allclose(losses.pairwise_log_probs(jnp.log(p1), jnp.log(p2), gate),
                               jnp.log(losses.pairwise_probs(p1, p2, gate)), rtol=1e-5)


def test_eq_14_the_gradient_in_gamma_of_the_mixtures_mean_is_q2_minus_q1():
    """∂J/∂Γ = Q2 − Q1 (Eq. 14) with Q1, Q2 the two critics' means: by jax.grad of the mixture's mean, and of
    the actor loss the update differentiates (−1/B of it per state)."""
    logits1, logits2, gate = _logits(2)
    p1, p2 = jax.nn.softmax(logits1), jax.nn.softmax(logits2)
    q1, q2 = losses.categorical_mean(p1, Z), losses.categorical_mean(p2, Z)
    mixture_mean = jax.grad(lambda g: jnp.sum(losses.categorical_mean(losses.pairwise_probs(p1, p2, g), Z)))(gate)
    np.testing.assert_allclose(mixture_mean, q2 - q1, rtol=1e-5)
    lam, logp = jnp.full(4, 0.5), jnp.full(4, -1.0)
    actor = jax.grad(losses.apaa_actor_loss, argnums=2)(q1, q2, gate, lam, logp, jnp.float32(0.2), jnp.float32(0.1))
    np.testing.assert_allclose(actor, -(q2 - q1) / 4, rtol=1e-5)


@pytest.mark.parametrize("mode", ["joint", "independent"])
def test_the_pairwise_critic_loss_by_hand_and_gamma_gets_no_gradient(mode):
    logits1, logits2, gate = _logits(3)
    target = jax.nn.softmax(jax.random.normal(jax.random.PRNGKey(4), (4, 5)))
    p1, p2 = jax.nn.softmax(logits1), jax.nn.softmax(logits2)
    if mode == "joint":  # −mean Σ t·log((1 − Γ)·p1 + Γ·p2)
        want = -jnp.mean(jnp.sum(target * jnp.log((1 - gate)[:, None] * p1 + gate[:, None] * p2), -1))
    else:
        want = -jnp.mean(jnp.sum(target * jnp.log(p1), -1)) - jnp.mean(jnp.sum(target * jnp.log(p2), -1))
    loss = losses.apaa_categorical_critic_loss(logits1, logits2, gate, target, mode)
    np.testing.assert_allclose(loss, want, rtol=1e-5)
    grads = jax.grad(losses.apaa_categorical_critic_loss, argnums=(2, 3))(logits1, logits2, gate, target, mode)
    assert all(not np.any(g) for g in grads)


def test_the_apaa_targets_mean_is_eq_8s_where_nothing_is_clipped():
    logits1, logits2, gate = _logits(5)
    p1, p2 = jax.nn.softmax(logits1), jax.nn.softmax(logits2)
    support = jnp.linspace(-20.0, 20.0, 5)
    reward, discount = jnp.array([1.0, -2.0, 0.5, 0.0]), jnp.array([0.5, 0.25, 0.0, 0.5])
    lam, logp, k, alpha = jnp.full(4, 0.3), jnp.array([-1.0, 0.5, 2.0, 0.0]), jnp.float32(0.2), jnp.float32(0.1)
    target = losses.apaa_categorical_target(reward, discount, p1, p2, gate, lam, logp, k, alpha, support)
    want = losses.apaa_target(reward, discount, losses.categorical_mean(p1, support),
                              losses.categorical_mean(p2, support), gate, lam, logp, k, alpha)
    np.testing.assert_allclose(losses.categorical_mean(target, support), want, rtol=1e-5)


# --------------------------------------------------------------------------- the learners


C51 = {name: algorithm(name).config(hidden_sizes=(16, 16), critic="c51", num_atoms=11, v_min=-10.0, v_max=10.0)
       for name in ("apaa", "sac", "td3", "ddpg")}


def test_apaa_q_value_is_the_mean_of_the_critics_mixture():
    agent = get_agent("apaa")
    state = jax.jit(agent.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), 5, 2, C51["apaa"])
    batch = random_transitions(jax.random.PRNGKey(1), 8, 5, 2)
    actor, critic = apaa_nets(C51["apaa"], 2)
    logits1, logits2 = critic.apply(state.critic_params, batch.obs, batch.action)
    assert logits1.shape == (8, 11)
    gate = actor.apply(state.actor_params, batch.obs)[3]
    mixture = losses.pairwise_probs(jax.nn.softmax(logits1), jax.nn.softmax(logits2), gate)
    np.testing.assert_allclose(agent.q_value(state, batch.obs, batch.action),
                               losses.categorical_mean(mixture, jnp.linspace(-10.0, 10.0, 11)), rtol=1e-5, atol=1e-6)
    q1, q2 = critic_values(C51["apaa"], (logits1, logits2))
    np.testing.assert_allclose(agent.q_value(state, batch.obs, batch.action), losses.pairwise_q(q1, q2, gate),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", ["apaa", "sac", "td3", "ddpg"])
def test_a_truncation_bootstraps_and_a_termination_cuts(name):
    """Only ``terminal`` cuts the bootstrap: a batch marked truncated updates exactly as an unmarked one."""
    agent = get_agent(name)
    state = jax.jit(agent.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), 5, 2, C51[name])
    batch = random_transitions(jax.random.PRNGKey(1), 8, 5, 2, terminal_rate=0.0)
    update = jax.jit(agent.update)
    plain, metrics = update(state, batch, jax.random.PRNGKey(2))
    truncated, _ = update(state, batch.replace(truncated=jnp.ones(8)), jax.random.PRNGKey(2))
    terminal, _ = update(state, batch.replace(terminal=jnp.ones(8)), jax.random.PRNGKey(2))
    assert_same_arrays(truncated.critic_params, plain.critic_params)
    assert any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(terminal.critic_params),
                                                         jax.tree.leaves(plain.critic_params)))
    assert 0.0 < float(metrics["critic_entropy"]) <= np.log(11) + 1e-6
    assert all(np.isfinite(v) for v in metrics.values())


# --------------------------------------------------------------------------- the keys


def test_every_learner_reads_the_critic_keys_and_help_lists_them():
    for algo in ("apaa", "sac", "sac_t", "brac", "td3", "ddpg"):
        cfg = build_config([f"algo={algo}", "preset=none", "agent.critic=c51", "agent.num_atoms=51", "agent.v_min=-5",
                            "agent.v_max=5"])
        assert (cfg.agent.critic, cfg.agent.num_atoms, cfg.agent.v_min, cfg.agent.v_max) == ("c51", 51, -5.0, 5.0)
    assert build_config(["preset=none"]).agent.critic == "mse"
    shown = describe_fields("apaa")
    assert all(f"agent.{key} " in shown for key in ("critic", "num_atoms", "v_min", "v_max"))


@pytest.mark.parametrize("override, message", [
    ("agent.critic=quantile", "agent.critic: must be one of mse, c51; got 'quantile'"),
    ("agent.num_atoms=1", "agent.num_atoms: must be in [2, inf); got 1"),
    ("agent.v_min=1000", "agent.v_min, agent.v_max: finite, with v_min < v_max (the c51 support); got 1000 and 1000"),
    ("agent.v_max=inf", "agent.v_min, agent.v_max: finite, with v_min < v_max (the c51 support); got -1000 and inf"),
])
def test_a_bad_critic_key_is_refused_in_one_line_naming_it(override, message):
    with pytest.raises(ConfigError) as error:
        build_config(["preset=none", override])
    assert str(error.value) == message


# --------------------------------------------------------------------------- learning and resuming


# 51 atoms (the default 101 cost twice the update time on a CPU) on [-1000, 0] for both learners: the pendulum's
# rewards are never positive, so its values lie below 0 (the default support [-1000, 1000] spends half its atoms
# on values it never takes; on it, at conftest.LEARN's seeds, APAA ended at -1,291, -158, -201 and SAC, slower
# there, at -216, -832, -275, its median within 330 of the bar).
PENDULUM_C51 = {"agent.critic": "c51", "agent.num_atoms": 51, "agent.v_min": -1000, "agent.v_max": 0}


@pytest.mark.parametrize("name", ["apaa", "sac"])
def test_learns_pendulum_with_the_c51_critic(name):
    """conftest.LEARN's run (three seeds from ``stable_seed("LEARN")``, 10,000 pendulum steps) with c51 critics,
    the same for both learners: the median final return beats LEARNED_RETURN = -600, as every mse learner's
    does (a random policy's evaluation scores about -1,220, a constant torque's at best about -960)."""
    from apaa_jax.runs.loop import train

    result = train(build_config(dict(LEARN, algo=name, **PENDULUM_C51)), write=False, progress=False)
    returns = [[round(x) for x in row["eval_return"]] for row in result.rows]
    assert median_final_return(result) > LEARNED_RETURN, returns


def test_a_c51_run_resumes_to_the_uninterrupted_epoch(tmp_path):
    """An APAA c51 run saved after an epoch and restored runs the next epoch bit for bit as the uninterrupted one."""
    cfg = build_config(ARGS + ["agent.critic=c51", "agent.num_atoms=21", "eval_every=100", "episode_length=40",
                               "warmup_steps=50"])
    assert_resumed_epoch_is_the_uninterrupted_one(cfg, tmp_path)
