"""The on-device loop: one compile, learning, seeds, the non-finite guard, the memory check."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import LEARN, LEARNED_RETURN, TINY, median_final_return, stable_seed

from apaa_jax import envs as envs_module
from apaa_jax.runs import loop as loop_module
from apaa_jax.core import replay
from apaa_jax.agents import get_agent
from apaa_jax.agents.common import observe
from apaa_jax.config import ConfigError, build_config, config_from_dict
from apaa_jax.envs import Pendulum, VectorEnv
from apaa_jax.runs.loop import NonFiniteError, train
from apaa_jax.training.memory import check_run_memory, run_memory
from apaa_jax.training.trainer import build_trainer, iteration_fn, learn_fn, sample_fn
from apaa_jax.training.value_bias import returns_to_go, value_bias


@pytest.fixture(scope="module")
def learned():
    return train(build_config(dict(LEARN, algo="apaa")), write=False, progress=False)  # conftest.LEARN's seeds


CONSTANT_TORQUES = (-1.0, -0.5, 0.0, 0.5, 1.0)


def simple_policy_evaluations(draws=64, episodes=10):
    """What the evaluation (the mean return of ``episodes`` pendulum episodes) gives a policy that learned nothing,
    ``draws`` times: {"random": uniform random actions, a: the constant action a} for a in CONSTANT_TORQUES."""
    env = VectorEnv(Pendulum(), episode_length=200)
    n = draws * episodes

    @jax.jit
    def rollout(key, constant, torque):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(jax.random.split(k_reset, n))

        def step(state, k):
            action = jnp.where(constant, torque, jax.random.uniform(k, (n, 1), minval=-1.0, maxval=1.0))
            state, tr, _ = env.step(state, action, auto_reset=False)
            return state, tr.reward
        _, rewards = jax.lax.scan(step, state, jax.random.split(k_act, 200))
        return rewards.sum(0).reshape(draws, episodes).mean(axis=1)

    key = jax.random.PRNGKey(0)
    out = {"random": rollout(key, False, 0.0)} | {a: rollout(key, True, a) for a in CONSTANT_TORQUES}
    return {name: np.asarray(means) for name, means in out.items()}


def test_apaa_learns_pendulum_beyond_any_random_policy(learned):
    """conftest.LEARN (three seeds from ``stable_seed("LEARN")`` vmapped, 10,000 env steps, squashed head): the
    median of the three final returns beats LEARNED_RETURN = -600, which no evaluation of a random policy (about
    -1,220, the best of 64 about -1,010) or of a constant torque (the best of 64 about -960, action 0) reaches."""
    best = {name: float(means.max()) for name, means in simple_policy_evaluations().items()}
    assert max(best.values()) < LEARNED_RETURN, best  # the bar means something
    assert median_final_return(learned) > LEARNED_RETURN, [[round(x) for x in r["eval_return"]] for r in learned.rows]


# The no-argument run (build_config([]): the fast preset's pendulum demo, squashed head, 20,480 env steps) cut to
# 8,192 env steps (6,144 of them learning) to keep the suite's time, three seeds from stable_seed of this test's
# name vmapped. 8,192 is the first evaluation at which the median of the final returns clears the bar: on the
# seeds 0-2 it was chosen on (every seed between -200 and -440 there, between -850 and -1,120 one evaluation
# earlier), and again on these fresh ones: -192, -159, -168 at 8,192 steps, -692, -923, -911 at 6,144. A random
# policy's evaluation scores about -1,220, a constant torque's at best about -960 (simple_policy_evaluations).
# It runs as the user runs it, through the CLI in a process of its own at XLA's default optimisation level (the
# suite's -O0 makes this run-time-bound test about 2.5x slower).
DEFAULT_RUN_STEPS = 8192
DEFAULT_RUN_RETURN = -600.0


def test_the_default_run_learns_pendulum_on_most_seeds(tmp_path):
    """The default command, shortened to DEFAULT_RUN_STEPS, for three seeds: the median of the final returns beats
    DEFAULT_RUN_RETURN, which no evaluation of a random policy or a constant torque reaches."""
    best = {name: float(means.max()) for name, means in simple_policy_evaluations().items()}
    assert max(best.values()) < DEFAULT_RUN_RETURN, best  # the bar means something
    run_dir = tmp_path / "run"
    changed = dict(total_steps=DEFAULT_RUN_STEPS, seed=stable_seed("test_the_default_run_learns_pendulum_on_most_seeds"),
                   num_seeds=3, tensorboard=False, checkpoint_every=0)
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "").replace("--xla_backend_optimization_level=0", ""))
    done = subprocess.run([sys.executable, "-m", "apaa_jax.train", *(f"{k}={v}" for k, v in changed.items()),
                           f"run_dir={run_dir}"], env=env, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.startswith("done: 8,192 env steps per seed (3 seeds)"), done.stdout
    saved = config_from_dict(yaml.safe_load((run_dir / "config.yaml").read_text()))
    assert saved == dataclasses.replace(build_config([]), run_dir=str(run_dir), **changed)  # the default, but these
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    final = rows[-1]["eval_return"]
    assert np.median(final) > DEFAULT_RUN_RETURN, [[round(x) for x in r["eval_return"]] for r in rows]


def test_each_jitted_function_is_traced_once_over_a_multi_epoch_run(learned):
    assert len(learned.rows) == 5
    assert learned.trainer.trace_counts == {"run_epoch": 1, "evaluate": 1}


def test_rows_carry_the_documented_metrics(learned):
    row = learned.rows[-1]
    for key in ("env_steps", "wall_s", "eval_return", "eval_return_mean", "critic_loss", "actor_loss", "gate",
                "lam", "k", "value_bias", "env_steps_per_s"):
        assert key in row, key
    assert row["env_steps"] == 10000 and len(row["eval_return"]) == 3
    assert 0.0 < row["k"] < 1.0 and 0.0 < row["gate"] < 1.0 and 0.0 < row["lam"] < 1.0
    # pendulum episodes (200 steps) are shorter than the horizon γ^h < 1e-2 (h = 459): no exact G_t
    assert row["value_bias"] == [None] or np.isnan(row["value_bias"][0])
    assert row["value_bias_soft"] == [None] or np.isnan(row["value_bias_soft"][0])
    assert {"larger_critic_weight", "q_above_min"} <= set(row["per_seed"])  # APAA's mechanism metrics


def test_returns_to_go_worked_by_hand():
    # one episode of 3 steps terminating at the last, γ = 0.5, rewards 1, entropy terms 10, 20, 30:
    # G = 1.75, 1.5, 1; G^soft_2 = 1, V_2 = 31, G^soft_1 = 1 + 0.5·31 = 16.5, V_1 = 36.5, G^soft_0 = 19.25
    # a second episode ends after its first step (alive 1, 0, 0) and is cut by the time limit
    reward = jnp.array([[1.0, 4.0], [1.0, 0.0], [1.0, 0.0]])
    terminal = jnp.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    alive = jnp.array([[1.0, 1.0], [1.0, 0.0], [1.0, 0.0]])
    bonus = jnp.array([[10.0, 5.0], [20.0, 7.0], [30.0, 9.0]])
    g, g_soft = returns_to_go(reward, terminal, alive, bonus, 0.5)
    np.testing.assert_allclose(g, [[1.75, 4.0], [1.5, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(g_soft, [[19.25, 4.0], [16.5, 0.0], [1.0, 0.0]])
    g0, soft0 = returns_to_go(reward, terminal, alive, jnp.zeros_like(bonus), 0.5)
    np.testing.assert_array_equal(soft0, g0)
    np.testing.assert_array_equal(g0, g)


def test_value_bias_worked_by_hand():
    # [T=3, S=2, N=1], γ = 0.5 (horizon 7 steps > T): only a terminated episode's steps qualify.
    # Seed 0 is the episode of test_returns_to_go_worked_by_hand: G = 1.75, 1.5, 1 and G^soft = 19.25, 16.5, 1;
    # Q = 2.75, 1.5, 0 gives errors 1, 0, −1 (mean 0, spread √(2/3)) and soft errors −16.5, −15, −1.
    # Seed 1 runs into the time limit: no step qualifies, NaN.
    q = jnp.array([[2.75, 9.0], [1.5, 9.0], [0.0, 9.0]])[..., None]
    reward = jnp.ones((3, 2, 1))
    terminal = jnp.array([[False, False], [False, False], [True, False]])[..., None]
    alive = jnp.ones((3, 2, 1), bool)
    bonus = jnp.array([[10.0, 1.0], [20.0, 1.0], [30.0, 1.0]])[..., None]
    got = jax.jit(value_bias, static_argnums=5)(q, reward, terminal, alive, bonus, 0.5)
    np.testing.assert_allclose(got["value_bias"], [0.0, np.nan], atol=1e-6)
    np.testing.assert_allclose(got["value_bias_std"], [np.sqrt(2 / 3), np.nan], rtol=1e-6)
    np.testing.assert_allclose(got["value_bias_soft"], [-32.5 / 3, np.nan], rtol=1e-6)
    hard = value_bias(q, reward, terminal, alive, jnp.zeros_like(bonus), 0.5)
    np.testing.assert_array_equal(hard["value_bias_soft"], hard["value_bias"])


@pytest.mark.parametrize("algo", ["sac", "apaa", "ddpg"])
def test_the_soft_value_bias_leaves_the_evaluation_as_it_was(algo, monkeypatch):
    """With γ = 0.5 (horizon 7 steps) pendulum's evaluation steps qualify. The entropy term's draws
    change nothing else the evaluation returns; without an entropy term the soft bias is the hard one."""
    cfg = build_config(dict(TINY, algo=algo, num_seeds=2, eval_episodes=3, **{"agent.discount": 0.5}))
    trainer = build_trainer(cfg)
    agents = trainer.init().agent
    got = jax.device_get(trainer.evaluate(agents, trainer.eval_keys(3)))
    assert np.all(np.isfinite(got["value_bias"])) and got["value_bias_soft"].shape == (2,)
    monkeypatch.delattr(trainer.agent, "entropy_bonus", raising=False)
    plain = build_trainer(cfg)
    hard_only = jax.device_get(plain.evaluate(agents, plain.eval_keys(3)))
    for key in ("eval_return", "episode_returns", "value_bias", "value_bias_std"):
        np.testing.assert_array_equal(got[key], hard_only[key], err_msg=key)
    np.testing.assert_array_equal(hard_only["value_bias_soft"], hard_only["value_bias"])
    if algo == "ddpg":
        np.testing.assert_array_equal(got["value_bias_soft"], got["value_bias"])
    else:  # the soft return adds the entropy terms, so its bias differs
        assert np.all(got["value_bias_soft"] != got["value_bias"]) and np.all(np.isfinite(got["value_bias_soft"]))


class EpochClock:
    """The loop's clock (``apaa_jax.runs.loop.time``, replaced), moved by the device alone: it reads one second more
    for each epoch whose results the device has finished computing (``jax.Array.is_ready``, which never
    waits), so it does not depend on how fast the machine is. A timer stopped once the epoch is done reads
    the epoch's whole second; one stopped at the epoch's asynchronous dispatch reads nothing."""

    def __init__(self):
        self.seconds, self.in_flight = 0.0, None

    def watch(self, outputs):
        self.in_flight = outputs
        return outputs

    def perf_counter(self) -> float:
        if self.in_flight is not None and all(x.is_ready() for x in jax.tree.leaves(self.in_flight)):
            self.seconds, self.in_flight = self.seconds + 1.0, None
        return self.seconds


def test_env_steps_per_s_times_the_epoch_itself_not_its_dispatch(monkeypatch):
    """The epoch's training seconds (steps / env_steps_per_s) end when its results are on the host: on a clock
    that only a finished epoch moves (``EpochClock``), every epoch, the first one and its compile included,
    takes exactly one second, and so does each row's wall-clock (the evaluation and logging move no clock)."""
    clock = EpochClock()
    real_alone = loop_module.alone

    def watched(trainer):
        cohort = real_alone(trainer)
        return dataclasses.replace(cohort, run_epoch=lambda states: clock.watch(cohort.run_epoch(states)))

    monkeypatch.setattr(loop_module, "alone", watched)
    monkeypatch.setattr(loop_module, "time", clock)
    cfg = build_config(dict(TINY, total_steps=600, warmup_steps=300, eval_every=200))
    rows = train(cfg, write=False, progress=False).rows
    assert [r["env_steps_per_s"] for r in rows] == [cfg.steps_per_epoch / 1.0] * 3
    assert [r["wall_s"] for r in rows] == [1.0, 2.0, 3.0]
    assert rows[-1]["learning_iterations"] > 0  # the epochs timed include updates, not only collection


def test_warmup_steps_do_no_update():
    cfg = build_config(dict(TINY, total_steps=300, warmup_steps=200, eval_every=100))
    rows = train(cfg, write=False, progress=False).rows
    assert [r["learning_iterations"] for r in rows] == [0, 1, 100]  # learning starts at env step 200


def test_seed_i_of_a_multi_seed_run_equals_a_run_with_seed_plus_i():
    base = dict(TINY, total_steps=150, warmup_steps=50, eval_every=150)
    together_run = train(build_config(dict(base, seed=0, num_seeds=2)), write=False, progress=False)
    alone_run = train(build_config(dict(base, seed=1, num_seeds=1)), write=False, progress=False)
    together, alone = together_run.state.agent, alone_run.state.agent
    for a, b in zip(jax.tree.leaves(together.actor_params), jax.tree.leaves(alone.actor_params)):
        np.testing.assert_allclose(a[1], b[0], rtol=1e-4, atol=1e-5)
    differs = [not np.allclose(a[0], a[1]) for a in jax.tree.leaves(together.actor_params)]
    assert all(differs)  # the two seeds do not share a key
    # The metrics row keeps each seed's learner scalars: seed 1's are the lone run's, and their mean is the row's.
    row, lone = together_run.rows[-1], alone_run.rows[-1]
    for key in ("gate", "lam", "q", "critic_gap", "logp"):
        assert len(row["per_seed"][key]) == 2, key
        np.testing.assert_allclose(row["per_seed"][key][1], lone[key], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.mean(row["per_seed"][key]), row[key], rtol=1e-6)


def test_every_metric_the_update_returns_is_logged_as_a_mean_and_per_seed(monkeypatch, tmp_path):
    sac = get_agent("sac")
    update = sac.update

    def update_with_an_extra_metric(state, batch, key):
        state, metrics = update(state, batch, key)
        return state, dict(metrics, twice_the_critic_loss=2.0 * metrics["critic_loss"])

    monkeypatch.setattr(sac, "update", update_with_an_extra_metric)
    cfg = build_config(dict(TINY, algo="sac", num_seeds=2, total_steps=100, warmup_steps=50, eval_every=100))
    train(cfg, run_dir=tmp_path / "run", progress=False)
    row = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    per_seed = row["per_seed"]["twice_the_critic_loss"]
    np.testing.assert_allclose(per_seed, 2.0 * np.asarray(row["per_seed"]["critic_loss"]), rtol=1e-6)
    np.testing.assert_allclose(row["twice_the_critic_loss"], np.mean(per_seed), rtol=1e-6)


def test_num_envs_fills_the_buffer_per_env():
    cfg = build_config(dict(TINY, num_envs=4, total_steps=80, warmup_steps=40, eval_every=40))
    result = train(cfg, write=False, progress=False)
    assert int(result.state.buffer.size[0]) == 80 and int(result.state.env_steps) == 80


def test_n_step_batches_follow_each_env_through_the_trainers_buffer():
    """``n_step`` reads env e's next step ``num_envs`` slots on: checked against a walk that finds each
    successor by its observation (the slot whose obs is this one's next_obs), across wrap-around
    (60 steps into 40 slots) and episode ends (a time limit every 5 steps)."""
    cfg = build_config(dict(TINY, num_envs=3, n_step=3, episode_length=5, buffer_size=40, batch_size=32, total_steps=60,
                            warmup_steps=60, eval_every=60))
    trainer = build_trainer(cfg)
    state = trainer.init()
    iteration = jax.jit(iteration_fn(cfg, trainer.env, trainer.agent))
    for _ in range(20):
        state, _ = iteration(state, None)
    buffer = jax.tree.map(lambda x: x[0], state.buffer)
    data = jax.tree.map(np.asarray, buffer.data)
    batch = jax.tree.map(np.asarray, jax.jit(sample_fn(cfg))(buffer, jax.random.PRNGKey(0)))
    gamma = cfg.agent.discount

    def successor(slot):
        match = np.flatnonzero(np.all(data.obs == data.next_obs[slot], axis=1))
        return int(match[0]) if len(match) else None

    for i in range(cfg.batch_size):
        slot = int(np.flatnonzero(np.all(data.obs == batch.obs[i], axis=1))[0])
        reward, steps = 0.0, 0
        while True:
            reward += gamma ** steps * data.reward[slot]
            steps += 1
            nxt = successor(slot)
            if steps == cfg.n_step or data.terminal[slot] or data.truncated[slot] or nxt is None:
                break
            assert nxt == (slot + cfg.num_envs) % cfg.buffer_size  # the layout the sampler assumes
            slot = nxt
        assert (batch.horizon[i], batch.truncated[i]) == (steps, data.truncated[slot])
        np.testing.assert_allclose(batch.reward[i], reward, rtol=1e-5)
        np.testing.assert_array_equal(batch.next_obs[i], data.next_obs[slot])
    assert set(batch.horizon.tolist()) == {1.0, 2.0, 3.0}


class NanPendulum(Pendulum):
    def step(self, state, action):
        return super().step(state, action).replace(reward=jnp.full((), jnp.nan))


@pytest.fixture
def nan_env():
    envs_module.register_env(envs_module.EnvSpec("nan_pendulum", NanPendulum, action_size=1, episode_length=200,
                                                 description="pendulum with NaN rewards"))
    yield
    envs_module.unregister_env("nan_pendulum")


def test_non_finite_loss_stops_with_the_step_and_keeps_the_log(nan_env, tmp_path):
    from apaa_jax.train import main

    run_dir = tmp_path / "run"
    settings = dict(TINY, env="nan_pendulum", total_steps=600, warmup_steps=300, eval_every=200, run_dir=run_dir)
    args = [f"{k}={v}" for k, v in settings.items()]  # each key once, as the command line wants
    assert main(args) == 3
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [200]  # the warm-up epoch was logged, then the guard fired
    assert rows[0]["learning_iterations"] == 0
    cfg = build_config(args)
    with pytest.raises(NonFiniteError, match="critic_loss.*400"):
        train(cfg, write=False, progress=False)


def test_buffers_that_cannot_fit_are_refused_naming_the_knobs():
    cfg = build_config(dict(TINY, buffer_size=10**9, num_seeds=64))
    with pytest.raises(ConfigError, match="buffer_size: replay buffers need .* lower buffer_size or num_seeds"):
        check_run_memory(build_trainer(cfg))
    # a transition of pendulum: obs and next obs (3 floats each), action (1), reward, terminal, truncation
    buffers = run_memory(build_trainer(build_config(TINY)))["buffer_size"]
    assert 5000 * (3 * 2 + 1 + 3) * 4 <= buffers < 5000 * (3 * 2 + 1 + 3) * 4 + 1024  # and a few counters


class CountingPendulum(Pendulum):
    """A pendulum that counts how often its reset and step are traced (each call runs at trace time)."""

    def __init__(self):
        self.traced = {"reset": 0, "step": 0}

    def reset(self, key):
        self.traced["reset"] += 1
        return super().reset(key)

    def step(self, state, action):
        self.traced["step"] += 1
        return super().step(state, action)


def test_init_and_the_epoch_share_one_trace_of_the_tasks_reset():
    task = CountingPendulum()
    trainer = build_trainer(build_config(dict(TINY, eval_every=10)), VectorEnv(task, episode_length=200))
    assert task.traced == {"reset": 1, "step": 0}  # init's (batched) reset, for the state's shapes
    assert trainer.obs_size == 3  # read off that trace, not traced again
    trainer.init.lower()
    trainer.run_epoch.lower(trainer.abstract_state)  # the epoch's auto-reset reuses init's trace
    trainer.run_epoch.lower(trainer.abstract_state)
    assert task.traced == {"reset": 1, "step": 1}


def test_an_env_not_yet_reset_traces_one_reset_for_its_observation_size():
    task = CountingPendulum()
    env = VectorEnv(task, episode_length=200)
    assert task.traced == {"reset": 0, "step": 0}
    assert env.obs_size == 3 and env.action_size == 1
    assert task.traced == {"reset": 1, "step": 0}
    assert env.obs_size == 3 and task.traced["reset"] == 1  # kept


@pytest.mark.parametrize("start_pool", [0, 3])
def test_trainer_init_is_type_stable(start_pool):
    trainer = build_trainer(build_config(dict(TINY, eval_every=10, start_pool=start_pool)))
    state = trainer.init()
    shapes = jax.tree.map(lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False)), state)
    state2, _ = trainer.run_epoch(state)
    assert jax.tree.map(lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False)), state2) == shapes


def test_a_runaway_policy_scale_is_named_with_the_seeds_and_the_fix():
    from apaa_jax.runs.health import DIVERGING_SCALE, diverging_scale_warning

    cfg = build_config(dict(TINY, num_seeds=3, **{"agent.squash": False}))  # the paper's literal head
    calm = dict(policy_scale=np.array([0.5, 2.0, DIVERGING_SCALE]))
    assert diverging_scale_warning(cfg, calm, 1000) is None
    assert diverging_scale_warning(cfg, dict(critic_loss=np.ones(3)), 1000) is None  # DDPG/TD3: no σ
    message = diverging_scale_warning(cfg, dict(policy_scale=np.array([0.5, 3e5, 150.0])), 12000)
    assert message.startswith("warning: policy scale σ reached 3e+05 in seed(s) [1, 2] by env step 12,000")
    assert "agent.squash=true" in message
    squashed = build_config(dict(TINY, num_seeds=3, **{"agent.squash": True}))
    assert "agent.squash" not in diverging_scale_warning(squashed, dict(policy_scale=np.array([1e3, 0, 0])), 1)


def test_learning_is_the_updates_one_after_the_other_each_on_its_own_normalised_batch():
    """``learn`` for every seed: ``updates_per_step`` updates, update u on a batch drawn with the
    u-th key split from the step's key (folded with 1) and normalised by the seed's statistics."""
    cfg = build_config(dict(TINY, algo="apaa", num_seeds=2, num_envs=4, updates_per_step=3, warmup_steps=10**6,
                            **{"agent.normalize_observations": True}))
    trainer = build_trainer(cfg)
    state = trainer.init()
    iteration = jax.jit(iteration_fn(cfg, trainer.env, trainer.agent))
    for _ in range(4):  # 64 warm-up transitions per seed in the buffers, statistics recorded
        state, _ = iteration(state, None)
    key = jax.vmap(lambda k: jax.random.fold_in(k, 7))(state.key)
    agent, metrics = jax.jit(learn_fn(cfg, trainer.agent))(state.agent, state.buffer, key)

    update = jax.jit(jax.vmap(get_agent("apaa").update))
    expected, losses = state.agent, []
    keys = jax.vmap(lambda k: jax.random.split(k, 3))(key)  # [S, U]
    for u in range(3):
        k = keys[:, u]
        batch = jax.vmap(lambda b, k: replay.sample(b, jax.random.fold_in(k, 1), cfg.batch_size))(state.buffer, k)
        batch = jax.vmap(lambda a, b: b.replace(obs=observe(a, b.obs), next_obs=observe(a, b.next_obs)))(
            expected, batch)
        expected, m = update(expected, batch, k)
        losses.append(m["critic_loss"])
    assert int(expected.steps[0]) == int(agent.steps[0]) == 3
    for got, want in zip(jax.tree.leaves(agent.critic_params), jax.tree.leaves(expected.critic_params)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    for got, want in zip(jax.tree.leaves(agent.actor_params), jax.tree.leaves(expected.actor_params)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["critic_loss"], np.mean(losses, axis=0), rtol=1e-5)
