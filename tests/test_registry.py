"""The algorithm registry: a toy algorithm registered from outside the package trains, logs its own metric and
resumes; every registration names exactly the agent keys its learner reads; the config takes, refuses and lists
keys by them; the figures style any registered algorithm."""

from __future__ import annotations

import dataclasses
import json
import sys

import jax
import numpy as np
import penalised_ddpg
import pytest
import yaml
from conftest import TINY

from apaa_jax import agents, plots
from apaa_jax.agents import Algorithm, register, unregister
from apaa_jax.agents.common import observe, record_observations
from apaa_jax.resume import resume_config
from apaa_jax.config import ConfigError, build_config, config_from_dict, config_to_dict
from apaa_jax.testing import random_transitions
from apaa_jax.train import main

TOY = "penalised_ddpg"


@pytest.fixture(scope="module")
def toy():
    """The toy registered for this module's tests and taken back after them, so no other test sees it."""
    spec = register(Algorithm(TOY, penalised_ddpg, penalised_ddpg.KEYS, config=penalised_ddpg.PenaltyConfig,
                              label="DDPG + penalty"))
    yield spec
    unregister(TOY)
    assert TOY not in agents.ALGORITHMS


def _rows(run_dir):
    """metrics.jsonl without the wall-clock and throughput fields."""
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s" and not k.endswith("_per_s")} for line in lines]


def test_a_registered_algorithm_trains_logs_its_own_metric_and_resumes_exactly(toy, tmp_path):
    from apaa_jax.loop import train

    cfg = build_config(dict(TINY, algo=TOY, total_steps=600, warmup_steps=200, eval_every=200,
                            **{"agent.action_penalty": 0.5}))
    assert isinstance(cfg.agent, penalised_ddpg.PenaltyConfig) and cfg.agent.action_penalty == 0.5
    whole = train(cfg, run_dir=tmp_path / "whole", progress=False)
    assert whole.finished and [row["env_steps"] for row in whole.rows] == [200, 400, 600]
    rows = _rows(tmp_path / "whole")
    assert len(rows) == 3 and all(np.isfinite(row["action_penalty"]) for row in rows)
    assert len(rows[-1]["per_seed"]["action_penalty"]) == 1
    saved = yaml.safe_load((tmp_path / "whole" / "config.yaml").read_text())
    assert saved["algo"] == TOY and saved["agent"]["action_penalty"] == 0.5
    assert set(saved["agent"]) == penalised_ddpg.KEYS  # the keys it reads, no other algorithm's

    first = train(cfg, run_dir=tmp_path / "chained", progress=False, time_limit_s=0.0)
    assert not first.finished and len(first.rows) == 1
    second = train(resume_config({"resume": str(tmp_path / "chained")}), progress=False)
    assert second.finished and _rows(tmp_path / "chained") == rows
    for x, y in zip(jax.tree.leaves(second.state.agent), jax.tree.leaves(whole.state.agent)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _keys_read(spec: Algorithm, **settings) -> set[str]:
    """The agent config fields ``spec``'s learner reads while its four functions and ``observe`` are traced,
    its config given ``settings``."""
    fields = {f.name for f in dataclasses.fields(spec.config)}
    read: set[str] = set()

    class Recording(spec.config):
        def __getattribute__(self, name):
            if name in fields and sys._getframe(1).f_code.co_name not in ("__eq__", "__hash__", "__repr__"):
                read.add(name)
            return object.__getattribute__(self, name)

    config = Recording(hidden_sizes=(8,), **settings)
    agent = spec.agent

    def everything(key):
        batch = random_transitions(key, 4, 3, 2)
        state = record_observations(agent.init(key, 3, 2, config), batch.obs)
        obs = observe(state, batch.obs)
        return (agent.act(state, obs, key, False), agent.act(state, obs, key, True),
                agent.q_value(state, obs, batch.action), agent.update(state, batch, key))

    jax.eval_shape(everything, jax.random.PRNGKey(0))
    return read


@pytest.mark.parametrize("name", [*agents.ALGORITHMS, TOY])
def test_each_registration_names_exactly_the_agent_keys_its_learner_reads(toy, name):
    spec = agents.algorithm(name)
    # the c51 critic's keys are read only with it on
    distributional = _keys_read(spec, critic="c51", num_atoms=3) if "critic" in spec.keys else set()
    assert _keys_read(spec) | distributional == set(spec.keys)


def test_a_key_the_algorithm_does_not_read_is_refused_as_an_override_and_passed_over_from_shared_settings(toy):
    with pytest.raises(ConfigError, match="agent.alpha: algo=ddpg does not read it; its agent keys: hidden_sizes"):
        build_config(["algo=ddpg", "agent.alpha=0.2"])
    with pytest.raises(ConfigError, match="agent.action_penalty: algo=sac does not read it"):
        build_config(["algo=sac", "agent.action_penalty=1"])  # a key of the toy's own config class
    with pytest.raises(ConfigError, match="agent.alphaa: unknown config key"):
        build_config(["algo=ddpg", "agent.alphaa=0.2"])
    grid = [build_config({"algo": algo}, shared=["agent.alpha=0.3", "agent.action_penalty=0.7"])
            for algo in ("apaa", "ddpg", TOY)]
    assert [c.agent.alpha for c in grid] == [0.3, 0.1, 0.1]  # only APAA reads α; the others keep the field value
    assert grid[2].agent.action_penalty == 0.7
    assert "alpha" not in config_to_dict(grid[1])["agent"]


def test_a_config_yaml_holding_every_algorithms_keys_builds_the_same_config():
    """A config.yaml written while the runs' configs held every agent key (the fast preset set SAC-t's target
    entropy for APAA's runs too) reads back as the config built now."""
    for algo in ("apaa", "td3", "sac_t"):
        cfg = build_config(["env=hopper", f"algo={algo}"])
        old = config_to_dict(cfg)
        old["agent"] = {f.name: getattr(cfg.agent, f.name) for f in dataclasses.fields(cfg.agent)}
        other = dict(target_entropy=-1.5, kl_weight=0.3, policy_delay=3, beta=0.5)  # another algorithm's values
        old["agent"].update({k: v for k, v in other.items() if k not in agents.algorithm(algo).keys})
        assert config_from_dict(old) == cfg, algo
    with pytest.raises(ConfigError, match="agent.beta: algo=td3 does not read it"):
        config_from_dict(config_to_dict(build_config(["algo=td3"])), {"agent.beta": 0.5})


def test_help_with_an_algorithm_lists_its_keys_as_it_gets_them(toy, capsys):
    assert main(["--help", "algo=td3"]) == 0
    out = capsys.readouterr().out
    agent_rows = {line.split()[0]: line.split()[2] for line in out.splitlines() if line.strip().startswith("agent.")}
    assert set(agent_rows) == {f"agent.{k}" for k in agents.algorithm("td3").keys}
    assert agent_rows["agent.tau_actor"] == "0.005"  # TD3's own value over the field's 1.0
    assert main(["--help", f"algo={TOY}", "preset=none"]) == 0
    out = capsys.readouterr().out
    assert "agent.action_penalty" in out and "agent.alpha " not in out
    assert main(["--help", "algo=ppo"]) == 2
    assert "algo: unknown algorithm 'ppo'" in capsys.readouterr().err


def test_figures_take_the_label_and_colour_of_the_registration_or_a_fallback_colour(toy):
    assert (plots.label("td3"), plots.color("td3")) == ("TD3", agents.algorithm("td3").color)
    assert plots.label(TOY) == "DDPG + penalty"
    named = {agents.algorithm(name).color for name in agents.ALGORITHMS if name != TOY}
    assert plots.color(TOY).startswith("#") and plots.color(TOY) not in named | {plots.color("unregistered")}


def test_a_registration_is_checked_when_it_is_made():
    with pytest.raises(ValueError, match="is registered already"):
        register(agents.algorithm("sac"))
    with pytest.raises(TypeError, match="its agent lacks init, act, update, q_value"):
        Algorithm("broken", object(), frozenset())
    with pytest.raises(ValueError, match="keys alphaa are not fields of AgentConfig"):
        Algorithm("typo", penalised_ddpg, {"alphaa"})
    with pytest.raises(ValueError, match="defaults set agent.beta, which are not among its keys"):
        Algorithm("typo", penalised_ddpg, penalised_ddpg.KEYS - {"action_penalty"}, defaults={"agent": {"beta": 0.5}})
