"""The algorithm registry: algorithms registered from outside the package (a toy learner, and a variant of SAC
with a config of its own) train, log their own metric, resume exactly and show in --help; every algorithm's
config class holds exactly the agent keys its learner reads; the config takes, refuses and lists keys by them;
the figures style any registered algorithm."""

from __future__ import annotations

import dataclasses
import json

import jax
import mean_penalised_sac
import numpy as np
import penalised_ddpg
import pytest
import yaml
from conftest import TINY

from apaa_jax import agents
from apaa_jax.analysis import plots
from apaa_jax.agents.agent_config import LearnerConfig
from apaa_jax.agents import Algorithm, register, unregister
from apaa_jax.agents.common import observe, record_observations
from apaa_jax.runs.resume import resume_config
from apaa_jax.config import ConfigError, build_config, config_from_dict, config_to_dict
from apaa_jax.core.testing import random_transitions
from apaa_jax.train import main

TOY = "penalised_ddpg"
SAC_VARIANT = "mean_penalised_sac"
# Each one's own agent key, a value for it, and its own metric.
OWN = {TOY: ("action_penalty", 0.5, "action_penalty"), SAC_VARIANT: ("mean_penalty", 0.5, "mean_penalty")}


@pytest.fixture(scope="module")
def toy():
    """The two algorithms registered for this module's tests, one ``register`` call each, and taken back after
    them, so no other test sees them."""
    register(Algorithm(TOY, penalised_ddpg, config=penalised_ddpg.PenaltyConfig, label="DDPG + penalty"))
    register(Algorithm(SAC_VARIANT, mean_penalised_sac.MEAN_PENALISED_SAC, config=mean_penalised_sac.MeanPenaltyConfig,
                       label="SAC + mean penalty"))
    yield agents.algorithm(TOY)
    for name in (TOY, SAC_VARIANT):
        unregister(name)
        assert name not in agents.ALGORITHMS


def _rows(run_dir):
    """metrics.jsonl without the wall-clock and throughput fields."""
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s" and not k.endswith("_per_s")} for line in lines]


@pytest.mark.parametrize("name", [TOY, SAC_VARIANT])
def test_a_registered_algorithm_trains_logs_its_own_metric_and_resumes_exactly(toy, name, tmp_path):
    from apaa_jax.runs.loop import train

    key, value, metric = OWN[name]
    spec = agents.algorithm(name)
    cfg = build_config(dict(TINY, algo=name, total_steps=600, warmup_steps=200, eval_every=200,
                            **{f"agent.{key}": value}))
    assert type(cfg.agent) is spec.config and getattr(cfg.agent, key) == value
    whole = train(cfg, run_dir=tmp_path / "whole", progress=False)
    assert whole.finished and [row["env_steps"] for row in whole.rows] == [200, 400, 600]
    rows = _rows(tmp_path / "whole")
    assert len(rows) == 3 and all(np.isfinite(row[metric]) for row in rows)
    assert len(rows[-1]["per_seed"][metric]) == 1
    saved = yaml.safe_load((tmp_path / "whole" / "config.yaml").read_text())
    assert saved["algo"] == name and saved["agent"][key] == value
    # the fields of its config class, in their order: no other algorithm's keys
    assert list(saved["agent"]) == [f.name for f in dataclasses.fields(spec.config)]

    first = train(cfg, run_dir=tmp_path / "chained", progress=False, time_limit_s=0.0)
    assert not first.finished and len(first.rows) == 1
    second = train(resume_config({"resume": str(tmp_path / "chained")}), progress=False)
    assert second.finished and _rows(tmp_path / "chained") == rows
    for x, y in zip(jax.tree.leaves(second.state.agent), jax.tree.leaves(whole.state.agent)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _keys_read(spec: Algorithm, **settings) -> set[str]:
    """The agent config fields ``spec``'s learner reads while its four functions and ``observe`` are traced,
    its config given ``settings``. The recording config compares, hashes and prints by identity, so that
    ``jit``'s use of it as static data reads no field; a field the learner reads that its class lacks
    fails the trace (AttributeError)."""
    fields = {f.name for f in dataclasses.fields(spec.config)}
    read: set[str] = set()

    class Recording(spec.config):
        __eq__, __hash__, __repr__ = object.__eq__, object.__hash__, object.__repr__

        def __getattribute__(self, name):
            if name in fields:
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


@pytest.mark.parametrize("name", [*agents.ALGORITHMS, TOY, SAC_VARIANT])
def test_each_algorithms_config_holds_exactly_the_agent_keys_its_learner_reads(toy, name):
    spec = agents.algorithm(name)
    # the c51 critic's keys are read only with it on
    distributional = _keys_read(spec, critic="c51", num_atoms=3) if "critic" in spec.keys else set()
    assert _keys_read(spec) | distributional == set(spec.keys)


def test_a_key_the_algorithm_does_not_read_is_refused_as_an_override_and_passed_over_from_shared_settings(toy):
    with pytest.raises(ConfigError, match="agent.alpha: algo=ddpg does not read it; its agent keys: hidden_sizes"):
        build_config(["algo=ddpg", "agent.alpha=0.2"])
    with pytest.raises(ConfigError, match="agent.action_penalty: algo=sac does not read it"):
        build_config(["algo=sac", "agent.action_penalty=1"])  # a key of the toy's own config class
    with pytest.raises(ConfigError, match="agent.mean_penalty: algo=sac does not read it"):
        build_config(["algo=sac", "agent.mean_penalty=1"])  # a key of a subclass of SAC's config
    with pytest.raises(ConfigError, match="agent.alphaa: unknown config key"):
        build_config(["algo=ddpg", "agent.alphaa=0.2"])
    grid = [build_config({"algo": algo}, shared=["agent.alpha=0.3", "agent.action_penalty=0.7"])
            for algo in ("apaa", "ddpg", TOY, SAC_VARIANT)]
    assert grid[0].agent.alpha == 0.3 and grid[3].agent.alpha == 0.3  # APAA and the SAC variant have α ...
    assert not any(hasattr(c.agent, "alpha") for c in grid[1:3])  # ... DDPG and the toy do not
    assert grid[2].agent.action_penalty == 0.7 and not hasattr(grid[3].agent, "action_penalty")
    assert "alpha" not in config_to_dict(grid[1])["agent"]


def test_a_config_yaml_holding_every_algorithms_keys_builds_the_same_config():
    """A config.yaml written while the runs' configs held every agent key (the fast preset set SAC-t's target
    entropy for APAA's runs too) reads back as the config built now."""
    for algo in ("apaa", "td3", "sac_t"):
        cfg = build_config(["env=hopper", f"algo={algo}"])
        old = config_to_dict(cfg)
        old["agent"] = {f.name: getattr(cfg.agent, f.name) for f in dataclasses.fields(cfg.agent)}
        other = dict(target_entropy=-1.5, kl_weight=0.3, policy_delay=3, beta=0.5, alpha=0.7)  # other algorithms' values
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
    # a variant of SAC registered from outside (in this process: a subprocess would not see it): SAC's keys and its own
    assert main(["--help", f"algo={SAC_VARIANT}", "preset=none"]) == 0
    agent_rows = {line.split()[0]: line.split()[2] for line in capsys.readouterr().out.splitlines()
                  if line.strip().startswith("agent.")}
    assert set(agent_rows) == {f"agent.{k}" for k in agents.algorithm("sac").keys} | {"agent.mean_penalty"}
    assert agent_rows["agent.mean_penalty"] == "0.1"
    assert main(["--help", "algo=ppo"]) == 2
    assert "algo: unknown algorithm 'ppo'" in capsys.readouterr().err


def test_figures_take_the_label_and_colour_of_the_registration_or_a_fallback_colour(toy):
    assert (plots.label("td3"), plots.color("td3")) == ("TD3", agents.algorithm("td3").color)
    assert plots.label(TOY) == "DDPG + penalty"
    named = {agents.algorithm(name).color for name in agents.ALGORITHMS if name not in OWN}
    assert plots.color(TOY).startswith("#") and plots.color(TOY) not in named | {plots.color("unregistered")}


def test_a_registration_is_checked_when_it_is_made():
    with pytest.raises(ValueError, match="is registered already"):
        register(agents.algorithm("sac"))
    with pytest.raises(TypeError, match="its agent lacks init, act, update, q_value"):
        Algorithm("broken", object(), LearnerConfig)
    with pytest.raises(TypeError, match="config must be a frozen dataclass subclassing LearnerConfig"):
        Algorithm("broken", penalised_ddpg, config=dict)

    class Undecorated(LearnerConfig):  # its annotation is no field: the class must be a dataclass itself
        action_penalty: float = 0.1

    with pytest.raises(TypeError, match="config must be a frozen dataclass subclassing LearnerConfig"):
        Algorithm("broken", penalised_ddpg, config=Undecorated)
