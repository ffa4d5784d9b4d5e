"""The five baselines of docs/algorithm.md#baselines behind the agent interface: updates on random data, the
properties that tell each algorithm apart, seeds under vmap, and learning on the pendulum."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import LEARN, LEARNED_RETURN, median_final_return

from apaa_jax.core import losses
from apaa_jax.agents import algorithm, get_agent
from apaa_jax.agents.common import gaussian_policy, sample_gaussian
from apaa_jax.agents.sac import SAC_T as sac_t
from apaa_jax.core.networks import Critic, DeterministicPolicy, TwinCritic
from apaa_jax.core.testing import first_adam_moment, gaussian_sample_by_hand, random_transitions

OBS, ACT, B = 5, 2, 32
ALGOS = ("ddpg", "td3", "sac", "sac_t", "brac")
# Each algorithm's config with τ_a < 1, which keeps a separate target actor, so the tests see its updates.
# Every test that can uses these configs: each other config is another compile of every function it touches.
CFG = {name: algorithm(name).config(hidden_sizes=(32, 32), tau_actor=0.5) for name in ("apaa", *ALGOS)}
SAC_KEYS = {"critic_loss", "actor_loss", "q", "critic_gap", "logp", "policy_scale", "alpha"}
METRIC_KEYS = {
    "ddpg": {"critic_loss", "actor_loss", "q"},
    "td3": {"critic_loss", "actor_loss", "q"},
    "sac": SAC_KEYS,
    "sac_t": SAC_KEYS | {"alpha_loss"},
    "brac": SAC_KEYS | {"kl"},
}


def random_batch(key, batch=B):
    return random_transitions(key, batch, OBS, ACT)


def leaves_close(a, b, **kw):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(x, y, **kw)


def leaves_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


def any_differs(a, b):
    return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


# Everything runs jitted: op-by-op (eager) Flax init and updates cost seconds of per-op compiles.
@functools.lru_cache(maxsize=None)
def jitted(name, fn):
    """The algorithm's ``fn`` under jit, compiled once per (name, fn) and static arguments."""
    static = dict(init=(1, 2, 3), act=(3,)).get(fn, ())
    return jax.jit(getattr(get_agent(name), fn), static_argnums=static)


def init(name, cfg=None, seed=0):
    """``init`` under CFG[name], then given ``cfg`` (if any): the variants tested here (target_noise, kl_weight,
    squash) have CFG's parameter shapes, and compiling init again (threefry on CPU) costs seconds per config."""
    cfg = CFG[name] if cfg is None else cfg
    state = jitted(name, "init")(jax.random.PRNGKey(seed), OBS, ACT, CFG[name])
    shapes = jax.eval_shape(lambda k: get_agent(name).init(k, OBS, ACT, cfg), jax.random.PRNGKey(seed))
    assert jax.tree.map(lambda x: (x.shape, x.dtype), shapes) == \
        jax.tree.map(lambda x: (x.shape, x.dtype), state.replace(config=cfg))
    return state.replace(config=cfg)


def update(name, state, batch_seed=1, key_seed=2):
    return jitted(name, "update")(state, random_batch(jax.random.PRNGKey(batch_seed)), jax.random.PRNGKey(key_seed))


# --------------------------------------------------------------------------- every algorithm


@pytest.mark.parametrize("name", ALGOS)
def test_update_is_finite_changes_critics_and_keeps_metric_keys(name):
    state = init(name)
    new, metrics = update(name, state)
    assert int(new.steps) == 1
    # targets: ω' ← τ_c·ω + (1 − τ_c)·ω', θ' ← τ_a·θ + (1 − τ_a)·θ' (TD3 too: its first iteration updates)
    polyak = lambda online, target, tau: jax.tree.map(lambda o, t: tau * o + (1 - tau) * t, online, target)  # noqa
    leaves_close(new.target_critic_params, polyak(new.critic_params, state.target_critic_params, CFG[name].tau_critic),
                 rtol=1e-6, atol=1e-7)
    leaves_close(new.target_actor_params, polyak(new.actor_params, state.target_actor_params, CFG[name].tau_actor),
                 rtol=1e-6, atol=1e-7)
    assert any_differs(state.critic_params, new.critic_params)
    assert any_differs(state.actor_params, new.actor_params)  # the first iteration updates the actor (TD3 too)
    for leaf in jax.tree.leaves(new):
        assert np.all(np.isfinite(leaf))
    assert set(metrics) == METRIC_KEYS[name]
    for key, value in metrics.items():
        assert np.shape(value) == () and np.isfinite(value), key
    # the same keys, shapes and dtypes on the next iteration (TD3: a non-actor iteration)
    newer, metrics2 = update(name, new, 3, 4)
    assert jax.tree.map(lambda x: (x.shape, x.dtype), metrics2) == jax.tree.map(lambda x: (x.shape, x.dtype), metrics)
    assert jax.tree.structure(newer) == jax.tree.structure(new)


@pytest.mark.parametrize("name", ALGOS)
def test_vmap_over_three_seeds_equals_separate_calls(name):
    agent, seeds = get_agent(name), 3
    keys = jax.random.split(jax.random.PRNGKey(7), seeds)
    steps = jnp.arange(seeds, dtype=jnp.int32)  # per-seed counters: TD3's delay must follow each seed's own
    singles = [jitted(name, "init")(k, OBS, ACT, CFG[name]).replace(steps=t) for k, t in zip(keys, steps)]
    states = jax.tree.map(lambda *x: jnp.stack(x), *singles)
    # init traces under vmap too (it is not compiled: stacking the single inits above is what it returns)
    vmapped_init = jax.eval_shape(jax.vmap(lambda k: agent.init(k, OBS, ACT, CFG[name])), keys)
    assert jax.tree.map(lambda x: (x.shape, x.dtype), vmapped_init) == \
        jax.tree.map(lambda x: (x.shape, x.dtype), states.replace(steps=jnp.zeros(seeds, jnp.int32)))
    batches = jax.vmap(random_batch)(jax.random.split(jax.random.PRNGKey(8), seeds))
    upd_keys = jax.random.split(jax.random.PRNGKey(9), seeds)
    new, metrics = jax.jit(jax.vmap(agent.update))(states, batches, upd_keys)
    take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    for i in range(seeds):
        ref, ref_metrics = jitted(name, "update")(singles[i], take(batches, i), upd_keys[i])
        leaves_close(take(new, i), ref, rtol=2e-5, atol=2e-6)
        leaves_close(take(metrics, i), ref_metrics, rtol=2e-5, atol=2e-6)
    for i in range(1, seeds):  # no seed shares another's key
        assert any_differs(take(new.critic_params, 0), take(new.critic_params, i))
    if name == "td3":  # seed 1 is at an odd iteration: its actor step is skipped, the others' are not
        assert any_differs(take(states.actor_params, 0), take(new.actor_params, 0))
        leaves_equal(take(states.actor_params, 1), take(new.actor_params, 1))
        assert any_differs(take(states.actor_params, 2), take(new.actor_params, 2))


@pytest.mark.parametrize("name", ("apaa", "ddpg", "sac"))  # the three targets: TD3's is DDPG's, SAC-t's and BRAC's SAC's
def test_an_n_step_batch_bootstraps_with_gamma_to_its_horizon(name):
    """A batch of 3-step transitions (``horizon`` 3) updates as a one-step batch under γ³ does."""
    batch = random_batch(jax.random.PRNGKey(1))
    n_step, one_step = init(name), init(name, dataclasses.replace(CFG[name], discount=CFG[name].discount ** 3))
    key = jax.random.PRNGKey(2)
    new, metrics = jitted(name, "update")(n_step, batch.replace(horizon=jnp.full((B,), 3.0)), key)
    ref, ref_metrics = jitted(name, "update")(one_step, batch, key)
    leaves_close(new.critic_params, ref.critic_params, rtol=1e-5, atol=1e-6)
    leaves_close(metrics, ref_metrics, rtol=1e-5, atol=1e-6)
    plain, _ = jitted(name, "update")(n_step, batch, key)
    assert any_differs(plain.critic_params, new.critic_params)  # the horizon changed the target


@pytest.mark.parametrize("name", ALGOS)
def test_act_and_q_value(name):
    state = init(name)
    act = jitted(name, "act")
    obs = 10 * jax.random.normal(jax.random.PRNGKey(3), (64, OBS))
    a1, a2 = (act(state, obs, jax.random.PRNGKey(k), False) for k in (4, 5))
    assert a1.shape == (64, ACT) and np.all(np.abs(a1) <= 1.0)
    assert any_differs(a1, a2)  # exploration noise
    d1, d2 = (act(state, obs, jax.random.PRNGKey(k), True) for k in (4, 5))
    np.testing.assert_array_equal(d1, d2)
    assert np.all(np.abs(d1) <= 1.0)
    q = jitted(name, "q_value")(state, obs, a1)
    assert q.shape == (64,) and np.all(np.isfinite(q))


# --------------------------------------------------------------------------- DDPG and TD3


def _adam_first_moment_matches(opt_state, grads):
    """Adam's first moment after one step is (1 − b1)·g = 0.1·g."""
    np.testing.assert_allclose(opt_state[0].mu, first_adam_moment(grads), rtol=1e-4, atol=1e-8)


def test_ddpg_has_one_critic_and_its_gradients_compose_the_losses():
    state, batch = init("ddpg"), random_batch(jax.random.PRNGKey(1))
    new, _ = update("ddpg", state)
    critic, policy = Critic(CFG["ddpg"].hidden_sizes), DeterministicPolicy(CFG["ddpg"].hidden_sizes, ACT)
    assert jax.tree.structure(state.critic_params) == jax.tree.structure(
        jax.eval_shape(critic.init, jax.random.PRNGKey(0), batch.obs, batch.action))

    @jax.jit
    def reference_grads(state, new):
        y = losses.ddpg_target(batch.reward, CFG["ddpg"].discount * (1 - batch.terminal),
                               critic.apply(state.target_critic_params, batch.next_obs,
                                            policy.apply(state.target_actor_params, batch.next_obs)))
        g_critic = jax.grad(lambda p: losses.td_critic_loss(critic.apply(p, batch.obs, batch.action), y))(
            state.critic_params)
        g_actor = jax.grad(lambda p: losses.deterministic_actor_loss(  # on the critic just updated
            critic.apply(new.critic_params, batch.obs, policy.apply(p, batch.obs))))(state.actor_params)
        return g_critic, g_actor

    g_critic, g_actor = reference_grads(state, new)
    _adam_first_moment_matches(new.critic_opt_state, g_critic)
    _adam_first_moment_matches(new.actor_opt_state, g_actor)


def test_td3_actor_and_targets_update_every_second_iteration_critics_every_iteration():
    cfg = CFG["td3"]  # τ_a = 0.5: a separate target actor, so its updates are visible
    state = init("td3", cfg)
    actor_losses = []
    for i in range(4):
        new, metrics = update("td3", state, 10 + i, 20 + i)
        assert any_differs(state.critic_params, new.critic_params), i
        on = i % cfg.policy_delay == 0
        assert any_differs(state.actor_params, new.actor_params) == on, i
        assert any_differs(state.target_actor_params, new.target_actor_params) == on, i
        assert any_differs(state.target_critic_params, new.target_critic_params) == on, i
        if not on:  # a discarded actor step leaves Adam's state alone too
            leaves_equal(new.actor_opt_state, state.actor_opt_state)
        actor_losses.append(float(metrics["actor_loss"]))
        state = new
    assert all(np.isfinite(actor_losses)) and len(set(actor_losses)) == 4  # reported on every iteration
    assert int(state.actor_opt_state[0].count) == 2


def test_td3_target_uses_the_smoothed_action():
    """With no smoothing noise TD3's critic target is the clipped double-Q target at μ'(s') itself."""
    batch = random_batch(jax.random.PRNGKey(1))
    assert CFG["td3"].target_noise > 0
    state = init("td3", dataclasses.replace(CFG["td3"], target_noise=0.0))
    quiet = update("td3", state)[0].critic_opt_state
    mu_noisy = update("td3", init("td3"))[0].critic_opt_state[0].mu
    critic, policy = TwinCritic(CFG["td3"].hidden_sizes), DeterministicPolicy(CFG["td3"].hidden_sizes, ACT)

    @jax.jit
    def reference_grads(state):
        a_next = policy.apply(state.target_actor_params, batch.next_obs)
        y = losses.td3_target(batch.reward, CFG["td3"].discount * (1 - batch.terminal),
                              *critic.apply(state.target_critic_params, batch.next_obs, a_next))
        return jax.grad(lambda p: losses.twin_critic_loss(*critic.apply(p, batch.obs, batch.action), y))(
            state.critic_params)

    _adam_first_moment_matches(quiet, reference_grads(state))
    assert any_differs(quiet[0].mu, mu_noisy)


# --------------------------------------------------------------------------- the SAC family


def test_sac_actor_gradient_composes_the_losses():
    state, batch, key = init("sac"), random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
    new, metrics = update("sac", state)
    policy, critic = gaussian_policy(CFG["sac"], ACT), TwinCritic(CFG["sac"].hidden_sizes)
    _, key_actor = jax.random.split(key)

    @jax.jit
    def reference_grads(state, new):
        def objective(params):
            action, logp = sample_gaussian(*policy.apply(params, batch.obs), key_actor, CFG["sac"].squash)
            q = jnp.minimum(*critic.apply(new.critic_params, batch.obs, action))  # the critics just updated
            return losses.sac_actor_loss(q, logp, jnp.float32(CFG["sac"].alpha))
        return jax.grad(objective)(state.actor_params)

    _adam_first_moment_matches(new.actor_opt_state, reference_grads(state, new))
    np.testing.assert_allclose(metrics["alpha"], CFG["sac"].alpha)


def _sac_t_log_alpha_step(scale_bias):
    """One SAC-t iteration from a policy whose scale is softplus(``scale_bias``) + min_scale everywhere,
    with the paper's literal (unsquashed) head, for which H̄ = 0.5 was chosen."""
    state = init("sac_t", dataclasses.replace(CFG["sac_t"], squash=False))
    heads = state.actor_params["params"]["mean_scale_heads"]  # member 1 is the scale head
    heads = dict(kernel=heads["kernel"].at[1].set(0.0), bias=heads["bias"].at[1].set(scale_bias))
    state = state.replace(actor_params={"params": {**state.actor_params["params"], "mean_scale_heads": heads}})
    new, metrics = update("sac_t", state)
    np.testing.assert_allclose(metrics["alpha"], CFG["sac_t"].alpha, rtol=1e-6)  # the α this iteration used: the initial one
    entropy = -float(metrics["logp"])  # the one-sample entropy estimate the temperature step sees
    return float(new.extra_params["log_alpha"] - state.extra_params["log_alpha"]), entropy


def test_sac_t_log_alpha_rises_when_entropy_is_below_target_and_falls_when_above():
    """The paper's target entropy H̄ = 0.5 against a narrow policy (σ ≈ 1.5e-4, entropy about −15 nats
    over 2 dims) and a broad one (σ ≈ 5, about +6 nats)."""
    assert CFG["sac_t"].target_entropy == 0.5
    up, entropy = _sac_t_log_alpha_step(scale_bias=-10.0)
    assert entropy < CFG["sac_t"].target_entropy
    np.testing.assert_allclose(up, CFG["sac_t"].alpha_lr, rtol=1e-3)  # Adam's first step: ±lr
    down, entropy = _sac_t_log_alpha_step(scale_bias=5.0)
    assert entropy > CFG["sac_t"].target_entropy
    np.testing.assert_allclose(down, -CFG["sac_t"].alpha_lr, rtol=1e-3)


def test_sac_t_rejects_a_zero_initial_alpha():
    with pytest.raises(ValueError, match="alpha"):
        sac_t.init(jax.random.PRNGKey(0), OBS, ACT, dataclasses.replace(CFG["sac_t"], alpha=0.0))


def test_brac_with_zero_kl_weight_equals_sac_exactly():
    state_b = init("brac", dataclasses.replace(CFG["brac"], kl_weight=0.0))
    state_s = init("sac")  # SAC has no kl_weight: its compiled update is shared with the other tests
    for i in range(3):
        state_b, metrics_b = update("brac", state_b, 10 + i, 20 + i)
        state_s, metrics_s = update("sac", state_s, 10 + i, 20 + i)
        leaves_equal(jax.tree.leaves(state_b), jax.tree.leaves(state_s))  # BRAC's config is SAC's and kl_weight
        assert float(metrics_b.pop("kl")) == 0.0
        leaves_equal(metrics_b, metrics_s)


def test_brac_kl_term_has_zero_gradient_at_theta_old():
    """θ_old is the actor the update starts from, so KL(π_θ ‖ π_θ_old) and its gradient are 0 there:
    with one gradient step per iteration the regulariser does not change BRAC's update (docs/algorithm.md#baselines)."""
    policy = gaussian_policy(CFG["brac"], ACT)
    params = jax.jit(policy.init)(jax.random.PRNGKey(0), jnp.zeros((1, OBS)))
    obs = random_batch(jax.random.PRNGKey(1)).obs

    @jax.jit
    def kl_and_grad(params, theta_old):
        old = jax.lax.stop_gradient(policy.apply(theta_old, obs))
        return jax.value_and_grad(lambda p: jnp.mean(losses.gaussian_kl(*policy.apply(p, obs), *old)))(params)

    kl, grads = kl_and_grad(params, params)
    assert float(kl) == 0.0
    for g in jax.tree.leaves(grads):
        np.testing.assert_allclose(g, 0.0, atol=1e-7)
    # away from θ_old the term is positive and has a gradient
    kl, grads = kl_and_grad(jax.tree.map(lambda x: x + 0.05, params), params)
    assert float(kl) > 0.0 and any(np.any(g != 0) for g in jax.tree.leaves(grads))


@pytest.mark.parametrize("squash", [True, False], ids=["squashed", "literal"])
@pytest.mark.parametrize("name", ("sac", "brac"))
def test_the_policy_head_option_is_the_sample_and_log_prob_it_names(name, squash):
    """``agent.squash`` in the SAC family, against the sample written out by hand
    (``apaa_jax.core.testing.gaussian_sample_by_hand``): squashed, a = tanh(μ + σε) and log π subtracts
    Σ log(1 − tanh²u); the paper's literal head, a = μ + σε and the Gaussian's log π. The update's ``logp``
    metric and its actor gradient (Adam's first moment: the critics just updated evaluated at a) are those of
    the hand sample; BRAC's loss adds α_d·KL(π_θ ‖ π_θ_old), written out in closed form."""
    cfg = dataclasses.replace(CFG[name], squash=squash)
    state, batch, key = init(name, cfg), random_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
    new, metrics = update(name, state)
    policy, critic = gaussian_policy(cfg, ACT), TwinCritic(CFG[name].hidden_sizes)
    _, key_actor = jax.random.split(key)
    kl_weight = cfg.kl_weight if name == "brac" else 0.0

    @jax.jit
    def reference(state, new):
        old_mean, old_scale = jax.lax.stop_gradient(policy.apply(state.actor_params, batch.obs))

        def objective(params):
            mean, scale = policy.apply(params, batch.obs)
            action, logp = gaussian_sample_by_hand(mean, scale, key_actor, squash)
            q = jnp.minimum(*critic.apply(new.critic_params, batch.obs, action))
            kl = jnp.sum(jnp.log(old_scale / scale) + (scale ** 2 + (mean - old_mean) ** 2) / (2 * old_scale ** 2) - 0.5,
                         axis=-1)
            return jnp.mean(cfg.alpha * logp - q) + kl_weight * jnp.mean(kl), logp
        return jax.grad(objective, has_aux=True)(state.actor_params)

    grads, logp = reference(state, new)
    _adam_first_moment_matches(new.actor_opt_state, grads)
    np.testing.assert_allclose(metrics["logp"], jnp.mean(logp), rtol=1e-5, atol=1e-6)


def test_critic_layer_norm_normalises_every_hidden_layer_of_a_single_critic():
    """``agent.critic_layer_norm`` on DDPG's one critic (an ``MLP``; APAA's twin ensemble is test_apaa_agent's):
    each hidden layer normalised over its units before its ReLU (zero mean, unit variance per sample, LayerNorm's
    ε = 1e-6), then LayerNorm's scale and offset, recomputed with plain matmuls on observations of scale 100.
    The critic after an update gives the recomputed Q; the update's ``q`` metric is the normalised critic's."""
    cfg = dataclasses.replace(CFG["ddpg"], critic_layer_norm=True)
    batch = random_batch(jax.random.PRNGKey(1))
    batch = batch.replace(obs=100 * batch.obs)
    state = jitted("ddpg", "init")(jax.random.PRNGKey(0), OBS, ACT, cfg)  # its own shapes: LayerNorm's parameters
    new, metrics = jitted("ddpg", "update")(state, batch, jax.random.PRNGKey(2))

    def critic_by_hand(params, layer_norm=True):
        layers = params["params"]["MLP_0"]
        x = np.concatenate([batch.obs, batch.action], axis=-1).astype(np.float64)
        for i in range(len(CFG["ddpg"].hidden_sizes)):
            z = x @ np.asarray(layers[f"Dense_{i}"]["kernel"], np.float64) + np.asarray(layers[f"Dense_{i}"]["bias"])
            if layer_norm:
                z = (z - z.mean(axis=-1, keepdims=True)) / np.sqrt(z.var(axis=-1, keepdims=True) + 1e-6)
                z = z * np.asarray(layers[f"LayerNorm_{i}"]["scale"]) + np.asarray(layers[f"LayerNorm_{i}"]["bias"])
            x = np.maximum(z, 0.0)
        out = layers[f"Dense_{len(CFG['ddpg'].hidden_sizes)}"]
        return (x @ np.asarray(out["kernel"], np.float64) + np.asarray(out["bias"]))[:, 0]

    q = critic_by_hand(new.critic_params)
    np.testing.assert_allclose(Critic(CFG["ddpg"].hidden_sizes, layer_norm=True).apply(new.critic_params, batch.obs, batch.action),
                               q, rtol=1e-4, atol=1e-5)
    assert np.abs(critic_by_hand(new.critic_params, layer_norm=False) - q).mean() > 1.0  # the normalisation matters
    np.testing.assert_allclose(metrics["q"], critic_by_hand(state.critic_params).mean(), rtol=1e-4, atol=1e-5)


# --------------------------------------------------------------------------- learning


@pytest.mark.parametrize("name", ALGOS)
def test_learns_pendulum(name):
    """conftest.LEARN, the APAA learning test's settings for every baseline alike (three seeds from
    ``stable_seed("LEARN")`` vmapped, 10,000 pendulum steps, hidden 64,64, batch 128): the median of the final
    returns beats LEARNED_RETURN = -600, which neither a random policy's evaluation (about -1,220; the best of
    64 about -1,010) nor a constant torque's (at best about -960) reaches. conftest lists each seed's figure."""
    from apaa_jax.config import build_config
    from apaa_jax.runs.loop import train

    result = train(build_config(dict(LEARN, algo=name)), write=False, progress=False)
    returns = [[round(x) for x in row["eval_return"]] for row in result.rows]
    assert median_final_return(result) > LEARNED_RETURN, returns


@pytest.mark.parametrize("name", ["sac", "sac_t", "brac"])
def test_entropy_bonus_is_minus_the_temperature_times_log_pi_of_a_sample(name):
    state = init(name)
    state = state.replace(extra_params={"log_alpha": jnp.log(jnp.float32(0.3))}) if name == "sac_t" else state
    obs, key = random_batch(jax.random.PRNGKey(3)).obs, jax.random.PRNGKey(4)
    _, logp = sample_gaussian(*gaussian_policy(CFG[name], ACT).apply(state.actor_params, obs), key, CFG[name].squash)
    alpha = 0.3 if name == "sac_t" else CFG[name].alpha  # SAC-t's learned α, the others' fixed one
    np.testing.assert_allclose(get_agent(name).entropy_bonus(state, obs, key), -alpha * logp, rtol=1e-5)
    assert not hasattr(get_agent("ddpg"), "entropy_bonus") and not hasattr(get_agent("td3"), "entropy_bonus")
