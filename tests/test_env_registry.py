"""The task registry: a toy task registered from outside the package with one ``register_env`` call trains
under a preset, gets the target entropy derived from its action size, resumes exactly and is listed by
``--help``; registrations are checked when made and when built; ``auto`` is derived for the run's task."""

from __future__ import annotations

import pytest
from conftest import TINY
from point_mass import PointMass
from test_checkpoint import assert_same_arrays, rows

from apaa_jax import envs
from apaa_jax.config import ConfigError, build_config, config_from_dict, config_to_dict
from apaa_jax.envs import EnvSpec, make_env, register_env, unregister_env
from apaa_jax.runs.resume import resume_config
from apaa_jax.train import main

TOY = "point_mass"


@pytest.fixture(scope="module")
def toy():
    """The toy task registered for this module's tests and taken back after them, so no other test sees it."""
    spec = register_env(EnvSpec(TOY, PointMass, action_size=2, episode_length=100,
                                description="a point mass on a plane, pushed to the origin"))
    yield spec
    unregister_env(TOY)
    assert TOY not in envs.ENV_NAMES


def test_a_registered_task_trains_under_a_preset_with_its_derived_target_entropy_and_resumes_exactly(toy, tmp_path):
    from apaa_jax.runs.loop import train

    cfg = build_config(dict(TINY, preset="fast", env=TOY, algo="sac_t", num_envs=2, updates_per_step=1,
                            total_steps=600, warmup_steps=200, eval_every=200, checkpoint_every=200))
    assert cfg.agent.target_entropy == -1.0  # −|A|/2 of the registration: the fast preset's auto
    whole = train(cfg, run_dir=tmp_path / "whole", progress=False)
    assert whole.finished and [row["env_steps"] for row in whole.rows] == [200, 400, 600]
    assert whole.trainer.env.episode_length == 100 and whole.rows[-1]["train_episodes"] > 0  # truncated episodes

    first = train(cfg, run_dir=tmp_path / "chained", progress=False, time_limit_s=0.0)
    assert not first.finished and len(first.rows) == 1
    second = train(resume_config({"resume": str(tmp_path / "chained")}), progress=False)
    assert second.finished and rows(tmp_path / "chained") == rows(tmp_path / "whole")
    assert_same_arrays(second.state, whole.state)


def test_the_target_entropy_is_derived_only_where_the_preset_asks_for_it(toy):
    def target_entropy(*args):
        return build_config([f"env={TOY}", "algo=sac_t", *args]).agent.target_entropy

    assert target_entropy() == target_entropy("preset=throughput") == -1.0
    assert target_entropy("preset=paper") == target_entropy("preset=none") == 0.5  # the paper's H̄
    assert target_entropy("preset=paper", "agent.target_entropy=auto") == -1.0
    assert target_entropy("agent.target_entropy=0.3") == 0.3  # a value given wins over the preset's auto
    assert build_config({"env": "humanoid", "algo": "sac_t"}, shared={"agent.target_entropy": "auto"},
                        ).agent.target_entropy == -8.5
    # the rule is applied for the run's task, wherever the task is named
    assert build_config(["algo=sac_t", "env=hopper", "agent.target_entropy=auto", "preset=none"]
                        ).agent.target_entropy == -1.5
    saved = config_to_dict(build_config([f"env={TOY}", "algo=sac_t"]))
    assert saved["agent"]["target_entropy"] == -1.0  # config.yaml holds the number, not auto
    assert config_from_dict(saved, {"agent.target_entropy": "auto", "env": "hopper"}).agent.target_entropy == -1.5
    with pytest.raises(ConfigError, match="agent.alpha: expected a number, got 'auto'"):
        build_config(["agent.alpha=auto"])  # only the keys of TASK_DERIVED have a rule
    with pytest.raises(ConfigError, match="env: unknown env 'cartpole'"):
        build_config(["env=cartpole", "algo=sac_t", "agent.target_entropy=auto"])


def test_a_registered_task_is_listed_by_help_and_in_the_errors(toy, capsys):
    """``--help`` is checked in this process, where this module registered the task; a fresh
    ``python -m apaa_jax.train`` lists it once ``plugins=`` names the registering module (test_plugins.py)."""
    assert main(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    tasks = lines[lines.index("Tasks (env=NAME):") + 1:][:len(envs.ENV_NAMES)]
    assert [line.split()[0] for line in tasks] == list(envs.ENV_NAMES) and envs.ENV_NAMES[-1] == TOY
    assert tasks[-1].split()[1:5] == ["|A|", "=", "2", "100"] and tasks[-1].endswith(toy.description)
    with pytest.raises(ConfigError, match=f"env: unknown env 'cartpole'; allowed: ant, .*, pendulum, {TOY}$"):
        build_config(["env=cartpole"])
    with pytest.raises(ConfigError, match=f"ls_iterations: {TOY} has no MuJoCo solver"):
        build_config([f"env={TOY}", "ls_iterations=4"])
    assert TOY not in envs.MJX_ENV_NAMES


def test_a_registration_is_checked_when_it_is_made_and_when_its_env_is_built(toy):
    with pytest.raises(ValueError, match="env: 'hopper' is registered already"):
        register_env(envs.env_spec("hopper"))
    with pytest.raises(ValueError, match="action_size must be a positive integer; got 0"):
        EnvSpec("broken", PointMass, action_size=0, episode_length=100)
    with pytest.raises(ValueError, match="episode_length must be a positive integer; got 1.5"):
        EnvSpec("broken", PointMass, action_size=2, episode_length=1.5)
    with pytest.raises(TypeError, match="factory must be a callable"):
        EnvSpec("broken", None, action_size=2, episode_length=100)
    with pytest.raises(ValueError, match="a task's name is letters, digits"):
        EnvSpec("bad=name", PointMass, action_size=2, episode_length=100)
    with pytest.raises(ValueError, match="env: unknown env 'nowhere'"):
        unregister_env("nowhere")
    register_env(EnvSpec("wrong_size", PointMass, action_size=3, episode_length=100))
    try:
        with pytest.raises(ValueError, match="env: wrong_size is registered with action_size 3, but its env's is 2"):
            make_env("wrong_size")
    finally:
        unregister_env("wrong_size")
    assert make_env(TOY).action_size == 2 and make_env(TOY, episode_length=7).episode_length == 7
