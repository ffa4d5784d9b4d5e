"""Vectorised stepping: the real last observation is kept, termination is told from truncation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apaa_jax.envs import Pendulum, PooledEnvState, VectorEnv
from apaa_jax.envs.pendulum import _SimpleState


class FallsOver:
    """A toy env that terminates when its counter reaches ``fall_at``; obs = [counter]."""

    observation_size, action_size = 1, 1

    def __init__(self, fall_at):
        self.fall_at = fall_at

    def reset(self, key):
        return _SimpleState(jnp.zeros(()), jnp.zeros((1,)), jnp.zeros(()), jnp.zeros(()))

    def step(self, state, action):
        count = state.pipeline_state + 1.0
        return state.replace(pipeline_state=count, obs=count[None], reward=jnp.ones(()),
                             done=(count >= self.fall_at).astype(jnp.float32))


def keys(n):
    return jax.random.split(jax.random.PRNGKey(0), n)


def test_truncation_keeps_the_real_last_observation_and_bootstraps():
    env = VectorEnv(Pendulum(), episode_length=5)
    state = env.reset(keys(3))
    action = jnp.full((3, 1), 0.3)
    step = jax.jit(env.step)
    for t in range(5):
        before = state
        state, tr, info = step(state, action)
    # the stored successor is what the dynamics produced from the pre-step state, not a reset
    raw_next = jax.vmap(env.env.step)(before.sim, action)
    np.testing.assert_allclose(tr.next_obs, raw_next.obs, rtol=1e-6)
    np.testing.assert_array_equal(info.truncated, True)
    np.testing.assert_array_equal(info.terminal, False)
    np.testing.assert_array_equal(tr.terminal, 0.0)  # a time limit bootstraps
    # the envs were reset: fresh time, fresh observation
    np.testing.assert_array_equal(state.time, 0)
    assert not np.allclose(state.sim.obs, tr.next_obs)
    np.testing.assert_array_equal(state.episode_return, 0.0)


def test_termination_is_terminal_and_not_truncated():
    env = VectorEnv(FallsOver(fall_at=3), episode_length=10)
    state = env.reset(keys(2))
    flags = []
    for _ in range(4):
        state, tr, info = env.step(state, jnp.zeros((2, 1)))
        flags.append((bool(info.terminal[0]), bool(info.truncated[0]), float(tr.terminal[0]),
                      float(tr.next_obs[0, 0]), float(info.episode_return[0])))
    assert flags[2] == (True, False, 1.0, 3.0, 3.0)  # the third step falls: terminal, real obs 3 kept
    assert flags[3][:4] == (False, False, 0.0, 1.0)  # then a new episode runs from the reset state
    assert not any(f[1] for f in flags)


def test_termination_on_the_time_limit_step_counts_as_terminal():
    env = VectorEnv(FallsOver(fall_at=3), episode_length=3)
    state = env.reset(keys(1))
    for _ in range(3):
        state, tr, info = env.step(state, jnp.zeros((1, 1)))
    assert bool(info.terminal[0]) and not bool(info.truncated[0]) and float(tr.terminal[0]) == 1.0


def test_envs_reset_independently_over_two_batch_axes():
    env = VectorEnv(FallsOver(fall_at=2), episode_length=100)
    state = env.reset(keys(6).reshape(2, 3, 2))
    state, _, _ = env.step(state, jnp.zeros((2, 3, 1)))
    # put one env one step behind: only it must not reset on the next step
    state = state.replace(sim=state.sim.replace(pipeline_state=state.sim.pipeline_state.at[1, 2].set(0.0)))
    state, _, info = env.step(state, jnp.zeros((2, 3, 1)))
    expected = np.ones((2, 3), bool)
    expected[1, 2] = False
    np.testing.assert_array_equal(info.terminal, expected)
    np.testing.assert_array_equal(state.time, np.where(expected, 0, 2))


def test_carried_state_keeps_its_dtypes_and_has_no_weak_types():
    env = VectorEnv(Pendulum(), episode_length=200)
    state = env.reset(keys(2))
    stepped, _, _ = jax.jit(env.step)(state, jnp.zeros((2, 1)))
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(stepped)):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert not getattr(a, "weak_type", False) and not getattr(b, "weak_type", False)


def test_fast_preset_gives_sac_t_brax_target_entropy_minus_half_the_action_size():
    """The fast preset follows Brax SAC: H̄ = −|A|/2 for each task (the paper's 0.5 is for its
    unsquashed head), lr 6e-4, no noise added to the stochastic policy's actions. |A| is the one each
    task registers, which is its built env's."""
    from apaa_jax.config import build_config
    from apaa_jax.envs import ENV_NAMES, env_spec, make_env

    for name in ENV_NAMES:
        agent = build_config(["preset=fast", f"env={name}", "algo=sac_t"]).agent  # the key is SAC-t's alone
        assert agent.target_entropy == -make_env(name).action_size / 2 == -env_spec(name).action_size / 2, name
        assert (agent.actor_lr, agent.critic_lr, agent.exploration_noise_std) == (6e-4, 6e-4, 0.0), name


def test_every_presets_config_of_every_task_and_algorithm_is_the_one_recorded():
    """``tests/fixtures/preset_configs.json`` holds ``config_to_dict`` of every preset × built-in task ×
    built-in algorithm as they were built when the presets still spelled out SAC-t's target entropy per task
    (before ``auto``): writing a preset differently must not change what it builds. Regenerate the file
    only with a change meant to change a preset's configs, and say which in the commit."""
    import json
    from pathlib import Path

    from apaa_jax.agents import ALGORITHMS
    from apaa_jax.config import available_presets, build_config, config_to_dict
    from apaa_jax.envs import ENV_NAMES

    recorded = json.loads((Path(__file__).parent / "fixtures" / "preset_configs.json").read_text())
    built = {f"{preset}/{env}/{algo}": config_to_dict(build_config([f"preset={preset}", f"env={env}", f"algo={algo}"]))
             for preset in available_presets() for env in ENV_NAMES for algo in ALGORITHMS}
    assert sorted(built) == sorted(recorded)
    for key in recorded:
        assert built[key] == recorded[key], key


@pytest.mark.parametrize("preset", ["fast", "throughput"])
def test_a_gpu_preset_gives_every_algorithm_of_a_task_the_same_loop_and_critics(preset):
    """The presets' comparisons are fair (issue 9): per task, every algorithm gets the same loop
    shape, n-step returns and critic LayerNorm, and APAA is the paper's (the joint critic loss of Eq. 9-10;
    a project-tuned variant such as the independent loss is a labelled cell of its own, never the
    default); only SAC-t's initial α and the exploration noise differ: the deterministic actors (DDPG,
    TD3) explore with N(0, 0.2²) added to μ(s), the stochastic ones by sampling, with no noise added."""
    from apaa_jax.agents.agent_config import GaussianPolicyConfig
    from apaa_jax.agents import ALGORITHMS
    from apaa_jax.config import build_config
    from apaa_jax.envs import ENV_NAMES

    for name in ENV_NAMES:
        configs = {algo: build_config([f"preset={preset}", f"env={name}", f"algo={algo}"]) for algo in ALGORITHMS}
        shared = {(c.num_envs, c.updates_per_step, c.batch_size, c.n_step, c.start_pool, c.agent.critic_layer_norm,
                   c.agent.normalize_observations) for c in configs.values()}
        assert len(shared) == 1, (name, shared)
        # the Gaussian head is the same for every algorithm that has one
        assert len({c.agent.squash for c in configs.values() if isinstance(c.agent, GaussianPolicyConfig)}) == 1, name
        assert configs["apaa"].agent.critic_loss == "joint", name
        assert {a: c.agent.exploration_noise_std for a, c in configs.items() if c.agent.exploration_noise_std} == {
            "ddpg": 0.2, "td3": 0.2}, name


def test_the_throughput_preset_is_the_massively_parallel_regime_on_every_mjx_task():
    """Thousands of envs, batches of at least 8,192, few updates per vectorised step, critic LayerNorm,
    observation normalisation and 3-step returns on the five MJX tasks; the pendulum demo stays CPU-sized."""
    from apaa_jax.config import build_config
    from apaa_jax.envs import ENV_NAMES

    for name in (n for n in ENV_NAMES if n != "pendulum"):
        cfg = build_config(["preset=throughput", f"env={name}"])
        assert cfg.num_envs >= 1024 and cfg.batch_size >= 8192 and cfg.updates_per_step <= 8, name
        assert cfg.n_step == 3 and cfg.agent.critic_layer_norm and cfg.agent.normalize_observations, name
        assert cfg.eval_every >= 64 * cfg.num_envs, name  # an evaluation (1,000 sequential steps) per >= 64 steps
    demo = build_config(["preset=throughput"])
    assert (demo.env, demo.num_envs, demo.total_steps) == ("pendulum", 16, 20480)


def test_the_fast_presets_per_task_critic_options():
    """Ant, halfcheetah and walker2d take critic LayerNorm, hopper and humanoid do not (docs/presets.md
    says why); APAA keeps the paper's joint loss on every task."""
    from apaa_jax.config import build_config

    for name, with_norm in [("ant", True), ("halfcheetah", True), ("walker2d", True),
                            ("hopper", False), ("humanoid", False)]:
        apaa = build_config(["preset=fast", f"env={name}", "algo=apaa"]).agent
        assert (apaa.critic_layer_norm, apaa.critic_loss) == (with_norm, "joint"), name


def test_only_the_fast_presets_humanoid_starts_episodes_from_a_start_pool():
    """``start_pool=8`` on humanoid in the fast preset (a faster start, and no worse learning: see
    docs/presets.md); every other task and the paper protocol keep a fresh reset per episode."""
    from apaa_jax.config import build_config
    from apaa_jax.envs import ENV_NAMES

    pools = {(p, name): build_config([f"preset={p}", f"env={name}"]).start_pool
             for p in ("paper", "fast") for name in ENV_NAMES}
    assert {key for key, pool in pools.items() if pool} == {("fast", "humanoid")}
    assert pools[("fast", "humanoid")] == 8


@pytest.mark.parametrize("name", ["hopper", "halfcheetah"])
def test_line_search_cap_of_the_presets_leaves_the_physics_unchanged(name):
    """The paper and fast presets cap hopper's and halfcheetah's MJX line search at 4 steps
    (``ls_iterations``) because the cap, not the steps a line search needs, sets the step's cost.
    That is only sound while the line search needs no more: from the same states and actions, the
    capped and the own (50-step) physics must give the same next observations, over enough random
    steps for the body to fall and touch the ground. A cap of 1 must not (else the comparison could
    not see a cap that bites)."""
    from apaa_jax.config import build_config
    from apaa_jax.envs import make_env
    from apaa_jax.core.testing import step_deviations

    assert {build_config([f"preset={p}", f"env={name}"]).ls_iterations for p in ("paper", "fast")} == {4}
    own, capped, tight = make_env(name), make_env(name, ls_iterations=4), make_env(name, ls_iterations=1)
    assert own.env.sys.opt.ls_iterations == 50 and capped.env.sys.opt.ls_iterations == 4

    obs = step_deviations(own, [capped, tight], 4, 300, jax.random.PRNGKey(0))["obs"]
    capped_diff, tight_diff = np.asarray(jnp.max(obs, axis=0))
    assert capped_diff <= 1e-5, capped_diff
    assert tight_diff > 1e-3, tight_diff


def test_a_mujoco_that_does_not_match_mjx_is_named_in_one_error(monkeypatch):
    """mujoco 4.1's models lack fields mujoco-mjx 3.x reads: the error names both versions and the fix."""
    import pytest
    from brax import envs as brax_envs
    from apaa_jax.envs import make_env

    def old_mjx_reads_a_dropped_field(name, backend):
        raise AttributeError("'mujoco._structs.MjModel' object has no attribute 'geom_solmix'")

    monkeypatch.setattr(brax_envs, "get_environment", old_mjx_reads_a_dropped_field)
    with pytest.raises(RuntimeError, match=r"env: hopper cannot be built: mujoco \S+ and mujoco-mjx \S+ do not match"):
        make_env("hopper")



def test_a_start_pool_begins_every_episode_from_one_of_that_envs_pooled_starts():
    pool = 4
    env = VectorEnv(Pendulum(), episode_length=3, start_pool=pool)
    state = env.reset(keys(5))
    starts = np.asarray(state.starts.obs)  # [env, pool, obs]
    assert starts.shape == (5, pool, 3)
    np.testing.assert_array_equal(state.sim.obs, starts[:, 0])  # the first episode: the pool's first start
    assert len({tuple(np.round(s, 6)) for s in starts.reshape(-1, 3)}) == 5 * pool  # independent draws
    step = jax.jit(env.step)
    picked = [set() for _ in range(5)]
    for _ in range(3 * 40):
        state, _, info = step(state, jnp.zeros((5, 1)))
        if bool(info.truncated[0]):  # every env ends together at the time limit
            for e in range(5):
                match = np.flatnonzero(np.all(np.isclose(starts[e], np.asarray(state.sim.obs[e])), axis=-1))
                assert match.size == 1, "a new episode starts from one of its own env's pooled states"
                picked[e].add(int(match[0]))
            np.testing.assert_array_equal(state.time, 0)
            np.testing.assert_array_equal(state.episode_return, 0.0)
    assert all(p == set(range(pool)) for p in picked)  # each start is picked, uniformly at random
    np.testing.assert_array_equal(state.starts.obs, starts)  # the pool itself never changes
    # evaluation's reset (pool=False) draws no pool; a batch of any rank gets one pool per env
    assert not isinstance(env.reset(keys(2), pool=False), PooledEnvState)
    assert env.reset(keys(6).reshape(2, 3, 2)).starts.obs.shape == (2, 3, pool, 3)


class MarkedReset(Pendulum):
    """A pendulum whose reset, alone, holds a ``cosh`` (a marker to find in a program's jaxpr)."""

    def reset(self, key):
        state = super().reset(key)
        return state.replace(obs=state.obs * (1.0 + 0.0 * jnp.cosh(state.obs[0])))


def test_with_a_start_pool_the_stepping_program_holds_no_reset_of_the_task():
    def stepping_jaxpr(start_pool):
        env = VectorEnv(MarkedReset(), episode_length=3, start_pool=start_pool)
        state = env.reset(keys(2))
        return str(jax.make_jaxpr(lambda s: env.step(s, jnp.zeros((2, 1))))(state))

    assert "cosh" in stepping_jaxpr(0)  # the control: auto-reset runs the task's reset
    assert "cosh" not in stepping_jaxpr(3)


def test_a_negative_start_pool_is_refused():
    with pytest.raises(ValueError, match="start_pool"):
        VectorEnv(Pendulum(), episode_length=3, start_pool=-1)
