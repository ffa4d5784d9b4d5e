"""One APAA update on random data: what changes, what is exact, and seeds under vmap."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from apaa_jax.agents import apaa
from apaa_jax.agents.apaa import ApaaConfig
from apaa_jax.agents.common import adam, target_actor
from apaa_jax.core.networks import APAAActor
from apaa_jax.core.testing import first_adam_moment, gaussian_sample_by_hand, random_transitions

OBS, ACT, B = 5, 2, 32
CFG = ApaaConfig(hidden_sizes=(32, 32))
UPDATE = jax.jit(apaa.update)  # one compile per config (a static field of the state)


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
    new, metrics = UPDATE(state, random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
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


def hand_target(state, batch, key):
    """y of Eq. 8 at the first update (k_0 = 0, τ_a = 1: the target actor is the actor), written out, with
    a' drawn by hand from the key the update draws it with."""
    cfg = state.config
    actor, critic = apaa._nets(cfg, ACT)
    key_next, _ = jax.random.split(key)
    mean_n, scale_n, lam_n, gate_n = actor.apply(state.actor_params, batch.next_obs)
    action_n, logp_n = gaussian_sample_by_hand(mean_n, scale_n, key_next, cfg.squash)
    q1_n, q2_n = critic.apply(state.target_critic_params, batch.next_obs, action_n)
    soft_value = (1 - gate_n) * q1_n + gate_n * q2_n - cfg.alpha * lam_n * logp_n
    return batch.reward + cfg.discount * (1 - batch.terminal) * soft_value


def critic_loss_by_hand(mode, state, batch, key):
    """(the loss, its gradient in the critics' parameters) of ``agent.critic_loss=mode``, from its gradient in
    the critics' outputs worked by hand and pulled back through the critics. joint regresses the pairwise Q
    of Eq. 9 (Eq. 10): ∂L/∂Q1 = (1 − Γ)(Q_Γ − y)/B, ∂L/∂Q2 = Γ(Q_Γ − y)/B; independent regresses each critic
    on its own (§4.1's prose): ∂L/∂Qi = (Qi − y)/B."""
    actor, critic = apaa._nets(state.config, ACT)
    y = hand_target(state, batch, key)
    gate = actor.apply(state.actor_params, batch.obs)[3]
    (q1, q2), pullback = jax.vjp(lambda p: critic.apply(p, batch.obs, batch.action), state.critic_params)
    if mode == "joint":
        q = (1 - gate) * q1 + gate * q2
        loss, cotangents = jnp.mean(0.5 * (q - y) ** 2), ((1 - gate) * (q - y) / B, gate * (q - y) / B)
    else:
        loss = jnp.mean(0.5 * (q1 - y) ** 2) + jnp.mean(0.5 * (q2 - y) ** 2)
        cotangents = ((q1 - y) / B, (q2 - y) / B)
    return loss, pullback(cotangents)[0]


@pytest.mark.parametrize("mode", ["joint", "independent"])
def test_the_critic_loss_option_is_the_regression_it_names(mode, one_update):
    """The update's critic loss and its gradient (Adam's first moment) are those of ``mode`` worked by hand,
    which differ from the other mode's."""
    state = one_update[0].replace(config=dataclasses.replace(CFG, critic_loss=mode))  # the same shapes
    batch, key = random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
    new, metrics = UPDATE(state, batch, key)
    loss, grads = critic_loss_by_hand(mode, state, batch, key)
    np.testing.assert_allclose(metrics["critic_loss"], loss, rtol=1e-5)
    np.testing.assert_allclose(new.critic_opt_state[0].mu, first_adam_moment(grads), rtol=1e-4, atol=1e-8)
    other_loss, other_grads = critic_loss_by_hand({"joint": "independent"}.get(mode, "joint"), state, batch, key)
    assert abs(float(other_loss) - float(loss)) > 0.1 * abs(float(loss))  # the check tells the two modes apart
    assert np.abs(first_adam_moment(other_grads) - first_adam_moment(grads)).max() > 1e-3


def test_critic_layer_norm_normalises_every_hidden_layer_of_each_critic():
    """``agent.critic_layer_norm``: each hidden layer of each critic is normalised over its units before its
    ReLU (zero mean, unit variance per sample; LayerNorm's ε = 1e-6), then scaled and offset by that critic's
    own parameters, recomputed here with plain matmuls on observations of scale 100 (pre-activations far from
    normalised). The critics after an update (scale and offset moved off 1 and 0) give the recomputed Q, and
    the update's ``q`` metric (Eq. 9 before its critic step) is that of the normalised critics."""
    cfg = dataclasses.replace(CFG, critic_layer_norm=True)
    batch = random_batch(jax.random.PRNGKey(1))
    batch = batch.replace(obs=100 * batch.obs)
    state = apaa.init(jax.random.PRNGKey(0), OBS, ACT, cfg)
    new, metrics = UPDATE(state, batch, jax.random.PRNGKey(2))
    actor, critic = apaa._nets(cfg, ACT)

    def critics_by_hand(params, layer_norm=True):
        trunk, heads = params["params"]["EnsembleTrunk_0"], params["params"]["heads"]
        qs, spread = [], []
        for m in (0, 1):
            x = np.concatenate([batch.obs, batch.action], axis=-1).astype(np.float64)
            for i in range(len(CFG.hidden_sizes)):
                z = x @ np.asarray(trunk[f"kernel_{i}"][m], np.float64) + np.asarray(trunk[f"bias_{i}"][m])
                if i == 0:  # the layer that sees the observations themselves
                    spread.append(z.std(axis=-1))
                if layer_norm:
                    z = (z - z.mean(axis=-1, keepdims=True)) / np.sqrt(z.var(axis=-1, keepdims=True) + 1e-6)
                    z = z * np.asarray(trunk[f"ln_scale_{i}"][m]) + np.asarray(trunk[f"ln_bias_{i}"][m])
                x = np.maximum(z, 0.0)
            qs.append((x @ np.asarray(heads["kernel"][m], np.float64) + np.asarray(heads["bias"][m]))[:, 0])
        return qs, np.concatenate(spread)

    (q1, q2), spread = critics_by_hand(new.critic_params)
    assert spread.min() > 10  # unnormalised, the first layer's units spread far wider than unit variance
    for got, want in zip(critic.apply(new.critic_params, batch.obs, batch.action), (q1, q2)):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    (p1, p2), _ = critics_by_hand(new.critic_params, layer_norm=False)
    assert np.abs(p1 - q1).mean() > 1.0  # without the normalisation the same parameters give another Q
    gate = np.asarray(actor.apply(state.actor_params, batch.obs)[3])
    (q1, q2), _ = critics_by_hand(state.critic_params)
    np.testing.assert_allclose(metrics["q"], np.mean((1 - gate) * q1 + gate * q2), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("squash", [True, False], ids=["squashed", "literal"])
def test_the_policy_head_option_is_the_sample_and_log_prob_it_names(squash, one_update):
    """``agent.squash`` against the sample written out by hand (``apaa_jax.core.testing.gaussian_sample_by_hand``):
    the squashed head's a = tanh(μ + σε) lies in (−1, 1) and its log π subtracts Σ log(1 − tanh²u); the
    literal head's a = μ + σε (μ the tanh of its MLP) leaves [−1, 1] and its log π is the Gaussian's. Seen in
    the update (its ``logp`` metric, and the actor's gradient through the critics at a, Eq. 11-12), in the
    target's entropy term and in the collected actions (exploration noise 0: a clipped to [−1, 1])."""
    cfg = dataclasses.replace(CFG, squash=squash)
    state = one_update[0].replace(config=cfg)  # the same shapes
    batch, key = random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
    new, metrics = UPDATE(state, batch, key)
    actor, critic = apaa._nets(cfg, ACT)
    _, key_actor = jax.random.split(key)

    def objective(params):  # −J of Eq. 11 at k_0 = 0, on the critics just updated
        mean, scale, lam, gate = actor.apply(params, batch.obs)
        action, logp = gaussian_sample_by_hand(mean, scale, key_actor, squash)
        q1, q2 = critic.apply(new.critic_params, batch.obs, action)
        return -jnp.mean((1 - gate) * q1 + gate * q2 - cfg.alpha * lam * logp), logp

    grads, logp = jax.grad(objective, has_aux=True)(state.actor_params)
    np.testing.assert_allclose(new.actor_opt_state[0].mu, first_adam_moment(grads), rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(metrics["logp"], jnp.mean(logp), rtol=1e-5, atol=1e-6)

    obs, key = jax.random.normal(jax.random.PRNGKey(3), (256, OBS)), jax.random.PRNGKey(4)
    mean, scale, lam, _ = actor.apply(state.actor_params, obs)
    action, logp = gaussian_sample_by_hand(mean, scale, key, squash)
    np.testing.assert_allclose(apaa.entropy_bonus(state, obs, key), -cfg.alpha * lam * logp, rtol=1e-4, atol=1e-6)
    quiet = state.replace(config=dataclasses.replace(cfg, exploration_noise_std=0.0))
    collected = jax.jit(apaa.act, static_argnums=3)(quiet, obs, key, False)
    sample, _ = gaussian_sample_by_hand(mean, scale, jax.random.split(key)[0], squash)
    np.testing.assert_allclose(collected, np.clip(sample, -1.0, 1.0), rtol=1e-5, atol=1e-6)
    if squash:
        assert np.all(np.abs(sample) < 1.0)
    else:
        assert np.mean(np.abs(sample) > 1.0) > 0.05  # a tenth or so of the samples lie outside [-1, 1]


def test_actor_gradient_equals_autodiff_of_the_composed_objective():
    """The vjp-shared actor step must give exactly the gradient of −J (Eq. 11) in the parameters."""
    from apaa_jax.core import losses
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
