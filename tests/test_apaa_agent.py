"""One APAA update on random data: what changes, what is exact, and seeds under vmap."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from apaa_jax.agents import apaa
from apaa_jax.agents.common import adam, target_actor
from apaa_jax.config import AgentConfig
from apaa_jax.networks import APAAActor
from apaa_jax.testing import first_adam_moment, random_transitions

OBS, ACT, B = 5, 2, 32
CFG = AgentConfig(hidden_sizes=(32, 32))


def random_batch(key, batch=B):
    return random_transitions(key, batch, OBS, ACT)


def leaves_close(a, b, **kw):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(x, y, **kw)


def any_differs(a, b):
    return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope="module")
def one_update():
    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, CFG)
    new, metrics = jax.jit(apaa.update)(state, random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    return state, new, metrics


def test_update_changes_critics_and_every_actor_head(one_update):
    old, new, _ = one_update
    member = lambda params, m: jax.tree.map(lambda x: x[m], params["params"]["EnsembleTrunk_0"])  # noqa: E731
    for m in (0, 1):  # Q1 and Q2
        assert any_differs(member(old.critic_params, m), member(new.critic_params, m)), m
    for m in range(4):  # policy mean, policy scale, Λ, Γ
        assert any_differs(member(old.actor_params, m), member(new.actor_params, m)), m
    heads = lambda params, name, m: jax.tree.map(lambda x: x[m], params["params"][name])  # noqa: E731
    for name, m in (("mean_scale_heads", 0), ("mean_scale_heads", 1), ("lam_gate_heads", 0), ("lam_gate_heads", 1)):
        assert any_differs(heads(old.actor_params, name, m), heads(new.actor_params, name, m)), (name, m)
    assert int(new.steps) == 1


def test_the_actor_is_four_separate_mlps_on_s():
    """Each output of the actor's 4-member ensemble is its own ReLU MLP on s (docs/algorithm.md#the-networks):
    member m of every trunk layer, then its head (member j of a 2-member ``EnsembleHead``), recomputed here
    with plain matmuls; a wiring error (a member fed another's features) fails it."""
    actor = APAAActor((8, 8), 3, min_scale=1e-4, squash=False)
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, 4))
    params = actor.init(jax.random.PRNGKey(2), obs)["params"]
    trunk = params["EnsembleTrunk_0"]

    def mlp(m, head, j):
        x = obs
        for i in range(2):
            x = jax.nn.relu(x @ trunk[f"kernel_{i}"][m] + trunk[f"bias_{i}"][m])
        return x @ params[head]["kernel"][j] + params[head]["bias"][j]

    mean, scale, lam, gate = actor.apply({"params": params}, obs)
    close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)  # noqa: E731
    close(mean, jnp.tanh(mlp(0, "mean_scale_heads", 0)))
    close(scale, jax.nn.softplus(mlp(1, "mean_scale_heads", 1)) + 1e-4)
    close(lam, jax.nn.sigmoid(mlp(2, "lam_gate_heads", 0)[:, 0]))
    close(gate, jax.nn.sigmoid(mlp(3, "lam_gate_heads", 1)[:, 0]))


def test_every_leaf_and_metric_is_finite(one_update):
    _, new, metrics = one_update
    for leaf in jax.tree.leaves(new):
        assert np.all(np.isfinite(leaf))
    assert set(metrics) == {"critic_loss", "actor_loss", "q", "critic_gap", "gate", "lam", "k", "logp", "policy_scale",
                            "larger_critic_weight", "q_above_min"}
    for name, value in metrics.items():
        assert np.isfinite(value), name
    assert float(metrics["k"]) == 0.0  # t = 0 at the first update: k_0 = 1 - β^0


def test_critic_gap_is_the_mean_of_q2_minus_q1_before_the_critic_step(one_update):
    old, _, metrics = one_update
    batch = random_batch(jax.random.PRNGKey(1))
    _, critic = apaa._nets(CFG, ACT)
    q1, q2 = critic.apply(old.critic_params, batch.obs, batch.action)
    np.testing.assert_allclose(metrics["critic_gap"], jnp.mean(q2 - q1), rtol=1e-5, atol=1e-7)
    assert float(metrics["critic_gap"]) != 0.0  # two independently initialised critics


def test_mechanism_metrics_are_the_weight_on_the_larger_critic_and_the_lift_above_the_min(one_update):
    old, new, metrics = one_update
    batch = random_batch(jax.random.PRNGKey(1))
    actor, critic = apaa._nets(CFG, ACT)
    q1, q2 = critic.apply(old.critic_params, batch.obs, batch.action)
    gate = actor.apply(old.actor_params, batch.obs)[3]
    np.testing.assert_allclose(metrics["larger_critic_weight"], jnp.mean(jnp.where(q2 > q1, gate, 1 - gate)), rtol=1e-5)
    lift = (1 - gate) * q1 + gate * q2 - jnp.minimum(q1, q2)
    np.testing.assert_allclose(metrics["q_above_min"], jnp.mean(lift), rtol=1e-4, atol=1e-7)
    assert float(metrics["q_above_min"]) > 0.0  # a mixture of two critics is never below their min
    # metrics only: the state of an update whose metrics are dropped (and so compiled away) is the same, bit for bit
    state_alone = jax.jit(lambda s, b, k: apaa.update(s, b, k)[0])(old, batch, jax.random.PRNGKey(2))
    for x, y in zip(jax.tree.leaves(state_alone), jax.tree.leaves(new)):
        np.testing.assert_array_equal(x, y)


def test_entropy_bonus_is_the_targets_entropy_term(one_update):
    state = one_update[1]
    obs, key = random_batch(jax.random.PRNGKey(3)).obs, jax.random.PRNGKey(4)
    actor, _ = apaa._nets(CFG, ACT)
    mean, scale, lam, _ = actor.apply(state.actor_params, obs)
    _, logp = apaa.sample_gaussian(mean, scale, key, CFG.squash)
    k = 1.0 - CFG.beta ** int(state.steps)
    np.testing.assert_allclose(apaa.entropy_bonus(state, obs, key), -CFG.alpha * (lam + k) * logp, rtol=1e-5)


def test_critic_targets_move_by_exactly_tau(one_update):
    old, new, _ = one_update
    tau = CFG.tau_critic
    expected = jax.tree.map(lambda online, target: tau * online + (1 - tau) * target,
                            new.critic_params, old.target_critic_params)
    leaves_close(new.target_critic_params, expected, rtol=1e-6, atol=1e-7)
    assert any_differs(new.target_critic_params, new.critic_params)


def test_target_actor_is_the_actor_when_tau_actor_is_one(one_update):
    old, new, _ = one_update
    assert old.target_actor_params == () and new.target_actor_params == ()  # no second copy carried
    assert target_actor(new) is new.actor_params


def test_tau_actor_one_updates_as_a_target_copy_equal_to_the_actor():
    """τ_a = 1 without a stored copy is the same update as a stored target that equals the actor
    (at init, where τ_a = 0.5 keeps a copy still equal to it): the target of Eq. 8 is the actor's."""
    batch, key = random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
    new_one, metrics_one = apaa.update(apaa.init(jax.random.PRNGKey(0), OBS, ACT, CFG), batch, key)
    copy = apaa.init(jax.random.PRNGKey(0), OBS, ACT, dataclasses.replace(CFG, tau_actor=0.5))
    new_copy, metrics_copy = apaa.update(copy, batch, key)
    leaves_close((new_one.actor_params, new_one.critic_params, metrics_one),
                 (new_copy.actor_params, new_copy.critic_params, metrics_copy), rtol=1e-6, atol=1e-7)


def test_adam_on_one_flat_vector_is_adam_per_leaf():
    """``agents.common.adam`` keeps its moments as one vector (fewer device operations per update,
    BENCHMARKS.md) and moves every parameter as Adam per leaf does, over several steps."""
    params = apaa.init(jax.random.PRNGKey(0), OBS, ACT, CFG).actor_params
    flat, per_leaf = adam(1e-3), optax.adam(1e-3)
    p_flat, s_flat, p_leaf, s_leaf = params, flat.init(params), params, per_leaf.init(params)
    for i in range(3):
        grads = jax.tree.map(lambda x: jax.random.normal(jax.random.PRNGKey(i), x.shape), params)
        u_flat, s_flat = flat.update(grads, s_flat, p_flat)
        u_leaf, s_leaf = per_leaf.update(grads, s_leaf, p_leaf)
        p_flat, p_leaf = optax.apply_updates(p_flat, u_flat), optax.apply_updates(p_leaf, u_leaf)
    assert jax.tree.structure(p_flat) == jax.tree.structure(params)
    leaves_close(p_flat, p_leaf, rtol=1e-6, atol=1e-7)
    assert any_differs(p_flat, params)


def test_tau_actor_below_one_keeps_a_separate_target():
    cfg = dataclasses.replace(CFG, tau_actor=0.5)
    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, cfg)
    new, _ = apaa.update(state, random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    expected = jax.tree.map(lambda a, t: 0.5 * a + 0.5 * t, new.actor_params, state.target_actor_params)
    leaves_close(new.target_actor_params, expected, rtol=1e-6, atol=1e-7)


def test_k_rises_with_the_update_count():
    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, CFG)
    update = jax.jit(apaa.update)
    batch = random_batch(jax.random.PRNGKey(1))
    ks = []
    for i in range(3):
        state, metrics = update(state, batch, jax.random.PRNGKey(i))
        ks.append(float(metrics["k"]))
    np.testing.assert_allclose(ks, [0.0, 1 - CFG.beta, 1 - CFG.beta**2], rtol=1e-5)


def test_vmap_over_ten_seeds_equals_ten_separate_updates():
    seeds = 10
    keys = jax.random.split(jax.random.PRNGKey(7), seeds)
    states = jax.vmap(lambda k: apaa.init(k, OBS, ACT, CFG))(keys)
    batches = jax.vmap(random_batch)(jax.random.split(jax.random.PRNGKey(8), seeds))
    upd_keys = jax.random.split(jax.random.PRNGKey(9), seeds)
    new, metrics = jax.jit(jax.vmap(apaa.update))(states, batches, upd_keys)
    single = jax.jit(apaa.update)
    for i in range(seeds):
        take = lambda tree: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
        ref, ref_metrics = single(apaa.init(keys[i], OBS, ACT, CFG), take(batches), upd_keys[i])
        leaves_close(take(new), ref, rtol=2e-5, atol=2e-6)
        leaves_close(take(metrics), ref_metrics, rtol=2e-5, atol=2e-6)
    # different seed keys give different parameters: no seed shares another's key
    for i in range(1, seeds):
        assert any_differs(jax.tree.map(lambda x: x[0], new.actor_params), jax.tree.map(lambda x: x[i], new.actor_params))


def test_act_respects_bounds_and_determinism():
    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, CFG)
    obs = jax.random.normal(jax.random.PRNGKey(3), (64, OBS)) * 10
    a1 = apaa.act(state, obs, jax.random.PRNGKey(4), False)
    a2 = apaa.act(state, obs, jax.random.PRNGKey(5), False)
    assert a1.shape == (64, ACT) and np.all(np.abs(a1) <= 1.0)
    assert any_differs(a1, a2)
    d1 = apaa.act(state, obs, jax.random.PRNGKey(4), True)
    d2 = apaa.act(state, obs, jax.random.PRNGKey(5), True)
    np.testing.assert_array_equal(d1, d2)


@pytest.mark.parametrize("overrides", [dict(squash=True), dict(critic_loss="independent"),
                                       dict(critic_layer_norm=True)])
def test_options_give_finite_updates(overrides):
    cfg = dataclasses.replace(CFG, **overrides)
    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, cfg)
    new, metrics = apaa.update(state, random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    assert all(np.isfinite(v) for v in metrics.values())
    assert any_differs(state.critic_params, new.critic_params)


def test_actor_gradient_equals_autodiff_of_the_composed_objective():
    """The vjp-shared actor step must give exactly the gradient of −J (Eq. 11) in the parameters."""
    from apaa_jax import losses
    from apaa_jax.agents.common import sample_gaussian

    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, CFG)
    batch, key = random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
    new, _ = apaa.update(state, batch, key)
    actor, critic = apaa._nets(CFG, ACT)
    _, key_actor = jax.random.split(key)

    def objective(params):
        mean, scale, lam, gate = actor.apply(params, batch.obs)
        action, logp = sample_gaussian(mean, scale, key_actor, CFG.squash)
        q1, q2 = critic.apply(new.critic_params, batch.obs, action)
        return losses.apaa_actor_loss(q1, q2, gate, lam, logp, jnp.float32(0.0), jnp.float32(CFG.alpha))

    grads = jax.grad(objective)(state.actor_params)
    np.testing.assert_allclose(new.actor_opt_state[0].mu, first_adam_moment(grads), rtol=1e-4, atol=1e-8)
