"""The buffer-state value bias (``buffer_bias=true``, the paper's Fig. 5; docs/algorithm.md#value-bias):
the reservoir is a uniform sample of the collected (state, action) pairs, a rollout from one of them is the
env stepped from it by hand (pendulum; MJX's hopper from its stored pipeline state), a constant critic gives
the bias worked by hand, a run with the reservoir resumes bit for bit and learns exactly as without it, a run
from before the reservoir resumes without one, and its figures reach the rows, the results files and Fig. 5."""

import dataclasses
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as scipy_stats

from apaa_jax.analysis import plots, results
from apaa_jax.core import reservoir
from apaa_jax.runs import checkpoint, resume, rundir
from apaa_jax.agents import apaa, ddpg
from apaa_jax.config import ConfigError, build_config
from apaa_jax.envs import make_env
from apaa_jax.runs.loop import train, train_cohort
from apaa_jax.training.memory import check_run_memory, run_memory
from apaa_jax.training.trainer import TrainerState, TrainerStateWithReservoir, build_trainer, buffer_rollout_fn
from apaa_jax.training.value_bias import buffer_value_bias

from conftest import TINY
from test_checkpoint import assert_same_arrays
from test_rundir import OLD_RUN

K = 16  # pairs per seed in the pendulum runs below
BIAS = dict(TINY, buffer_bias=True, buffer_bias_states=K, num_seeds=2, num_envs=2, total_steps=300, warmup_steps=100,
            eval_every=100, checkpoint_every=100, keep_checkpoints=3, **{"agent.discount": 0.9})
HORIZON = 44  # ⌈log 0.01 / log 0.9⌉: the rollouts' steps


def _science(rows):
    """The rows without their clock fields, NaN as None (as metrics.jsonl holds it): equal rows compare equal."""
    def plain(value):
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, list):
            return [plain(v) for v in value]
        return None if isinstance(value, float) and np.isnan(value) else value
    return [plain({k: v for k, v in row.items() if k != "wall_s" and not k.endswith("_per_s")}) for row in rows]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """APAA on pendulum with the reservoir: 3 epochs of 100 env steps per seed, 2 seeds, a checkpoint after each."""
    return train(build_config(dict(BIAS, algo="apaa")), run_dir=tmp_path_factory.mktemp("bias") / "run",
                 progress=False)


# --------------------------------------------------------------------------- the reservoir


def test_the_reservoir_is_a_uniform_sample_of_every_state_offered():
    """64 states offered 8 at a time to a reservoir of 4, 20,000 times over: each state is held with probability
    4/64. Chi-square over the 64 counts (covariance of a uniform 4-subset: p(1−p)·N/(N−1) on the diagonal),
    refused above its 0.999 quantile: a correct reservoir fails 1 seed in 1,000 (this seed is fixed). Keeping
    the first of two states of one batch drawing the same slot instead of the later one fails it."""
    n, batch, k, repeats = 64, 8, 4, 20_000
    spec = reservoir.packing({"index": jnp.zeros((batch,))}, 1)

    @jax.jit
    def held(key):
        def offer(r, chunk):
            index, key = chunk
            return reservoir.add(r, spec, {"index": index}, -index[:, None], key), None

        chunks = jnp.arange(n, dtype=jnp.float32).reshape(n // batch, batch)
        r, _ = jax.lax.scan(offer, reservoir.init(spec, k, 1), (chunks, jax.random.split(key, n // batch)))
        return r.states["float32"][:, 0], r.action[:, 0], r.offered

    states, actions, offered = jax.device_get(jax.vmap(held)(jax.random.split(jax.random.PRNGKey(0), repeats)))
    np.testing.assert_array_equal(actions, -states)  # each state kept with the action taken in it
    assert np.all(np.diff(np.sort(states, axis=1), axis=1) > 0) and np.all(offered == n)  # never a state twice
    counts = np.bincount(states.astype(int).ravel(), minlength=n)
    p = k / n
    chi2 = np.sum((counts - repeats * p) ** 2) / (repeats * p * (1 - p) * n / (n - 1))
    assert chi2 < scipy_stats.chi2.ppf(0.999, n - 1), (chi2, counts)


def test_the_first_states_fill_the_reservoir_in_order_and_pack_back_bit_for_bit():
    states = {"x": jnp.arange(12.0).reshape(3, 2, 2), "flag": jnp.array([True, False, True]),
              "count": jnp.array([[1, 2], [3, 4], [5, 6]], jnp.int32), "empty": jnp.zeros((3, 0))}
    spec = reservoir.packing(states, 1)
    r = reservoir.add(reservoir.init(spec, 5, 1), spec, states, jnp.arange(3.0)[:, None], jax.random.PRNGKey(0))
    assert int(r.offered) == 3 and np.asarray(reservoir.held(r)).tolist() == [True] * 3 + [False] * 2
    back = reservoir.unpack(spec, r.states)
    for name, x in states.items():
        assert back[name].dtype == x.dtype and np.array_equal(np.asarray(back[name][:3]), np.asarray(x)), name
    np.testing.assert_array_equal(r.action[:3, 0], [0.0, 1.0, 2.0])


# --------------------------------------------------------------------------- the bias by hand


def test_a_constant_critic_gives_the_bias_worked_by_hand():
    """[T=4, S=2, K=3], γ = 0.5, reward 1 and entropy term 2 at every step, Q = 5. Seed 0: pair 0 runs the four
    steps, G = 1.875 and G^soft = 1 + 0.5·3 + 0.25·3 + 0.125·3 = 3.625; pair 1 terminates at its second step,
    G = 1.5 and G^soft = 1 + 0.5·(2 + 1) = 2.5; pair 2 is not held. Errors 3.125 and 3.5 (mean 3.3125, spread
    0.1875), soft errors 1.375 and 2.5. Seed 1 holds no pair: NaN."""
    q = jnp.full((2, 3), 5.0)
    reward = jnp.ones((4, 2, 3))
    terminal = jnp.zeros((4, 2, 3), bool).at[1, 0, 1].set(True)
    alive = jnp.ones((4, 2, 3), bool).at[2:, 0, 1].set(False)
    reward = jnp.where(alive, reward, 0.0)
    held = jnp.array([[True, True, False], [False, False, False]])
    got = jax.jit(buffer_value_bias, static_argnums=6)(q, reward, terminal, alive, jnp.full((4, 2, 3), 2.0), held, 0.5)
    np.testing.assert_allclose(got["return"], [1.6875, np.nan], rtol=1e-6)
    np.testing.assert_allclose(got["bias"], [3.3125, np.nan], rtol=1e-6)
    np.testing.assert_allclose(got["bias_std"], [0.1875, np.nan], rtol=1e-5)
    np.testing.assert_allclose(got["bias_soft"], [(1.375 + 2.5) / 2, np.nan], rtol=1e-6)


def _stepped_by_hand(trainer, agents, starts, first_action, steps):
    """Rewards [steps, K] of pendulum stepped from one seed's ``starts`` by its own ``step``: ``first_action``,
    then the policy mean, one jitted call per step."""
    step = jax.jit(jax.vmap(trainer.env.env.step))
    act = jax.jit(lambda obs: trainer.policy_mean(agents, obs))
    sim, action, rewards = starts, first_action, []
    for _ in range(steps):
        sim = step(sim, action)
        rewards.append(np.asarray(sim.reward))
        action = act(sim.obs)
    return np.stack(rewards)


def test_a_rollout_from_a_reservoir_state_is_pendulum_stepped_by_hand_from_it(run, monkeypatch):
    trainer, state = run.trainer, run.state
    assert isinstance(state, TrainerStateWithReservoir) and np.all(np.asarray(state.reservoir.offered) == 300)
    assert trainer.trace_counts == {"run_epoch": 1, "evaluate": 1, "buffer_bias": 1}
    starts = reservoir.unpack(reservoir.packing(state.env.sim, 2), state.reservoir.states)  # [S, K]
    action = np.asarray(state.reservoir.action)
    # each pair is a visited state whole (its observation that of its angle and speed) with the action taken
    # in it: a transition of the replay buffer
    np.testing.assert_allclose(starts.obs, jax.vmap(jax.vmap(trainer.env.env._obs))(starts.pipeline_state), atol=1e-6)
    data = jax.device_get(state.buffer.data)
    for s in range(2):
        for i in range(K):
            same = np.all(data.obs[s] == np.asarray(starts.obs[s, i]), axis=1)
            assert np.any(same & np.all(data.action[s] == action[s, i], axis=1)), (s, i)

    seed0 = jax.tree.map(lambda x: x[0], state.agent)
    by_hand = _stepped_by_hand(trainer, seed0, jax.tree.map(lambda x: x[0], starts), action[0], HORIZON)
    records = jax.device_get(jax.jit(buffer_rollout_fn(trainer.cfg, trainer.env, trainer.agent))(
        state.agent, starts, state.reservoir.action, jax.random.split(jax.random.PRNGKey(1), 2)))
    assert records["reward"].shape == (HORIZON, 2, 2 * K)  # the policy mean's rollouts, then a sample's
    np.testing.assert_array_equal(records["reward"][0, 0, :K], by_hand[0])  # the first step takes the stored action
    np.testing.assert_array_equal(records["reward"][0, :, K:], records["reward"][0, :, :K])  # in both rollouts
    np.testing.assert_allclose(records["reward"][:, 0, :K], by_hand, rtol=1e-4, atol=1e-3)

    g = np.sum(0.9 ** np.arange(HORIZON)[:, None] * by_hand.astype(np.float64), axis=0)  # G_0 of each pair [K]
    keys = trainer.eval_keys(2)
    out = jax.device_get(trainer.buffer_bias(state.agent, state.reservoir, keys))
    assert run.rows[-1]["buffer_bias"] == {name: values.tolist() for name, values in out.items()}  # the last row's
    np.testing.assert_allclose(out["return"][0], g.mean(), rtol=1e-4)
    q = np.asarray(apaa.q_value(seed0, starts.obs[0], action[0]))  # observations as they are: not normalised here
    np.testing.assert_allclose(out["q"][0], np.mean(q), rtol=1e-5)
    np.testing.assert_allclose(out["bias"][0], np.mean(q - g), rtol=1e-4, atol=1e-2)
    assert np.all(out["states"] == K) and np.all(np.isfinite(out["bias_sampled"]))

    # a constant critic: Q − G is 5 − G of the rollouts stepped by hand
    monkeypatch.setattr(apaa, "q_value", lambda agents, obs, action: jnp.full(obs.shape[:1], 5.0))
    constant = build_trainer(trainer.cfg)
    got = jax.device_get(constant.buffer_bias(state.agent, state.reservoir, keys))
    np.testing.assert_allclose(got["q"], 5.0)
    np.testing.assert_allclose(got["bias"][0], 5.0 - g.mean(), rtol=1e-4)
    np.testing.assert_allclose(got["bias_std"][0], g.std(), rtol=1e-3)


def test_an_mjx_rollout_starts_exactly_from_a_stored_pipeline_state():
    """Hopper's start states (qpos and qvel drawn around the standing pose) stored with an action each: unpacked,
    every leaf of the pipeline state is the stored one bit for bit, and the rollout's step from it is hopper's own
    step from it. One program (compiling MJX's reset and step), so that the test takes one compile."""
    cfg = build_config(dict(TINY, env="hopper", algo="ddpg", buffer_bias=True, buffer_bias_states=3,
                            **{"agent.discount": 0.01, "agent.hidden_sizes": "8,8"}))  # one step: 0.01¹ ≤ 0.01
    env = make_env("hopper", 50)
    agents = jax.vmap(lambda k: ddpg.init(k, env.obs_size, env.action_size, cfg.agent))(jax.random.split(
        jax.random.PRNGKey(0), 1))
    rollout = buffer_rollout_fn(cfg, env, ddpg)

    @jax.jit
    def stored_and_rolled_out(key):
        k_reset, k_action, k_offer, k_rollout = jax.random.split(key, 4)
        sims = jax.tree.map(lambda x: x[0], env.reset(jax.random.split(k_reset, 3)[None]).sim)  # [3]
        action = jax.random.uniform(k_action, (3, env.action_size), minval=-1, maxval=1)
        spec = reservoir.packing(sims, 1)
        held = reservoir.add(reservoir.init(spec, 3, env.action_size), spec, sims, action, k_offer)
        starts = reservoir.unpack(spec, held.states)
        records = rollout(agents, jax.tree.map(lambda x: x[None], starts), held.action[None], k_rollout[None])
        return sims, starts, records, jax.vmap(env.env.step)(starts, action)

    sims, starts, records, by_hand = jax.device_get(stored_and_rolled_out(jax.random.PRNGKey(3)))
    for (path, x), (_, y) in zip(jax.tree_util.tree_flatten_with_path(starts)[0],
                                 jax.tree_util.tree_flatten_with_path(sims)[0]):
        assert x.dtype == y.dtype and np.array_equal(x, y), jax.tree_util.keystr(path)
    assert np.all(starts.pipeline_state.qvel != 0)
    assert records["reward"].shape == (1, 1, 3)
    np.testing.assert_allclose(records["reward"][0, 0], by_hand.reward, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(records["terminal"][0, 0], by_hand.done > 0.5)


# --------------------------------------------------------------------------- resume and training


def test_a_run_with_the_reservoir_resumes_bit_identically(run, tmp_path):
    """Its newest checkpoint removed (as if killed after the one at 200 env steps), the run resumes and ends with
    the uninterrupted run's rows, buffer-state bias included, and its state, reservoir included."""
    run_dir = shutil.copytree(run.run_dir, tmp_path / "run")
    shutil.rmtree(rundir.checkpoints_dir(run_dir) / "300")
    resumed = train(resume.resume_config({"resume": str(run_dir)}), progress=False)
    assert _science(rundir.read_metrics(run_dir)) == _science(rundir.read_metrics(run.run_dir))
    assert "buffer_bias" in resumed.rows[-1]
    assert_same_arrays(resumed.state, run.state)


def test_the_reservoir_changes_no_training_figure(run):
    """Its draws take a key stream of their own: without it the run learns, collects and evaluates the same."""
    plain = train(dataclasses.replace(run.trainer.cfg, buffer_bias=False, run_dir=""), write=False, progress=False)
    state = run.state
    assert_same_arrays(plain.state, TrainerState(agent=state.agent, buffer=state.buffer, env=state.env, key=state.key,
                                                 env_steps=state.env_steps))
    assert _science(plain.rows) == [{k: v for k, v in row.items() if not k.startswith("buffer_bias")}
                                    for row in _science(run.rows)]


def test_a_cohort_member_fills_its_reservoir_as_it_would_alone(run, tmp_path):
    """Beside a TD3 run without one, in one env batch (``train_cohort``): the APAA run's rows and state, reservoir
    included, are those of the run alone."""
    td3 = build_config(dict(BIAS, algo="td3", buffer_bias=False, seed=5))
    together = train_cohort([run.trainer.cfg, td3], run_dirs=[tmp_path / "apaa", tmp_path / "td3"])
    assert _science(rundir.read_metrics(tmp_path / "apaa")) == _science(rundir.read_metrics(run.run_dir))
    assert_same_arrays(together[0].state, run.state)
    assert "buffer_bias" not in together[1].rows[-1] and type(together[1].state) is TrainerState


def test_a_run_from_before_the_reservoir_resumes_without_one_and_cannot_gain_one(tmp_path):
    """Its config.yaml has no buffer_bias, so it resumes with the reservoir off, its checkpoints' layout; asking
    for the reservoir on resuming it changes the computation and is refused."""
    run_dir = shutil.copytree(OLD_RUN, tmp_path / "old")
    cfg = resume.resume_config({"resume": str(run_dir)})
    trainer = build_trainer(cfg)
    assert not cfg.buffer_bias and type(trainer.abstract_state) is TrainerState
    reader = checkpoint.Checkpoints(run_dir, write=False)
    meta = reader.read_meta(200, resume.META_KEYS)
    reader.close()
    assert checkpoint.misfit(meta, trainer.abstract_state) is None
    asked = resume.resume_config({"resume": str(run_dir), "buffer_bias": True})
    with pytest.raises(ConfigError, match=r"^resume: the config differs .*: buffer_bias \(saved False, asked True\)$"):
        resume.resume(asked, build_trainer(asked))


# --------------------------------------------------------------------------- config and memory


def test_the_bias_needs_a_discount_below_one():
    with pytest.raises(ConfigError, match=r"^buffer_bias: its rollouts stop where γ\^t < 0.01, so it needs "
                                          r"agent.discount < 1; got 1"):
        build_config(dict(TINY, buffer_bias=True, **{"agent.discount": 1.0}))
    assert build_config(dict(TINY, **{"agent.discount": 1.0})).agent.discount == 1.0  # off, γ = 1 is allowed


def test_the_run_memory_check_counts_the_reservoir_and_its_rollouts():
    plain = build_trainer(build_config(dict(BIAS, buffer_bias=False)))
    assert "buffer_bias_states" not in run_memory(plain)
    small = build_trainer(build_config(BIAS))
    per_state = 2 * HORIZON * 6 * 4  # two rollouts per pair (APAA's mean and sample), each step's records
    assert run_memory(small)["buffer_bias_states"] >= BIAS["num_seeds"] * K * per_state
    big = build_trainer(build_config(dict(BIAS, buffer_bias_states=10 ** 8)))
    with pytest.raises(ConfigError, match=r"^buffer_bias_states: the run needs .*buffer-state bias .*allowed at most"):
        check_run_memory(big)


# --------------------------------------------------------------------------- rows, results, Fig. 5


def test_the_rows_reach_the_results_files_and_fig5_in_the_papers_form(run, tmp_path):
    cell = results.read_run_curves(run.run_dir)
    assert {"q", "q1", "q2", "return", "bias", "bias_std", "bias_soft", "return_sampled", "bias_sampled",
            "bias_sampled_std", "bias_sampled_soft", "states"} == set(cell.buffer_bias)
    np.testing.assert_array_equal(cell.buffer_bias["q"][:, -1], run.rows[-1]["buffer_bias"]["q"])
    back = results.read_cell(results.write_cell(cell, tmp_path / "results"))
    for name, values in cell.buffer_bias.items():
        np.testing.assert_allclose(back.buffer_bias[name], values, rtol=1e-5)
    # APAA's policy is stochastic: its true Q is the sampled rollouts' return
    np.testing.assert_array_equal(plots.curve_values(back, "buffer_q_true"), back.buffer_bias["return_sampled"])
    other = dataclasses.replace(back, algo="td3", buffer_bias={k: v for k, v in back.buffer_bias.items()
                                                               if "sampled" not in k})
    np.testing.assert_array_equal(plots.curve_values(other, "buffer_q_true"), back.buffer_bias["return"])
    written = plots.write_figures([back, other], tmp_path / "figures", n_boot=100, band_boot=100)
    assert tmp_path / "figures" / "fig5_q_estimate.png" in written
    lines = (tmp_path / "figures" / "fig5_q_estimate.csv").read_text().splitlines()
    assert {(line.split(",")[1], line.split(",")[2]) for line in lines[1:]} == {
        (algo, field) for algo in ("apaa", "td3") for field in ("buffer_q", "buffer_q_true")}
    axes = plots.q_estimate([back, other], n_boot=100).axes[0]
    assert sorted(line.get_linestyle() for line in axes.get_lines()) == ["-", "-", "--", "--"]
    bare = dataclasses.replace(back, buffer_bias={})
    assert not any("q_estimate" in p.name for p in plots.write_figures([bare], tmp_path / "bare", n_boot=100,
                                                                       band_boot=100))
