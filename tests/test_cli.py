"""The command line: every bad input exits 2 with one line naming the key, before writing anything."""

import dataclasses
import subprocess
import sys

import jax
import pytest
import yaml

from apaa_jax import agents
from apaa_jax.config import ConfigError, TrainConfig, available_presets, build_config
from apaa_jax.config.fields import _config_fields
from apaa_jax.train import main

BAD = [
    (["nonsense=1"], "nonsense: unknown config key"),
    (["alpha=0.2"], "alpha: unknown config key; did you mean agent.alpha?"),
    (["env=cartpole"], "env: unknown env 'cartpole'; allowed: ant, halfcheetah, hopper, walker2d, humanoid"),
    (["algo=ppo"], "algo: unknown algorithm 'ppo'"),
    (["num_seeds=ten"], "num_seeds: expected an integer, got 'ten'"),
    (["num_seeds=2.5"], "num_seeds: expected an integer"),
    (["tensorboard=maybe"], "tensorboard: expected true or false"),
    (["agent.beta=1.0"], "agent.beta: must be in (0, 1)"),
    (["agent.beta=0"], "agent.beta: must be in (0, 1)"),
    (["agent.actor_lr=-3e-4"], "agent.actor_lr: must be in (0, inf)"),
    (["agent.critic_lr=0"], "agent.critic_lr: must be in (0, inf)"),
    (["agent.discount=1.5"], "agent.discount: must be in [0, 1]"),
    (["num_envs=0"], "num_envs: must be in [1, inf)"),
    (["batch_size=512", "buffer_size=256"], "batch_size: must not exceed buffer_size (256)"),
    (["agent.critic_loss=mean"], "agent.critic_loss: must be one of joint, independent"),
    (["agent.compute_dtype=float16"], "agent.compute_dtype: must be one of float32, bfloat16; got 'float16'"),
    (["agent.hidden_sizes=0,3"], "agent.hidden_sizes: expected a comma-separated list of positive integers"),
    (["preset=nope"], "preset: unknown preset 'nope'"),
    (["env=pendulum", "ls_iterations=4"], "ls_iterations: pendulum has no MuJoCo solver; allowed only for ant,"),
    (["ls_iterations=-1"], "ls_iterations: must be in [0, inf)"),
    (["env=pendulum", "physics=warp"], "physics: warp is MJX's Warp implementation; pendulum has no MJX physics"),
    (["env=hopper", "physics=cuda"], "physics: must be one of jax, warp; got 'cuda'"),
    (["total_steps"], "'total_steps': overrides are key=value"),
    (["total_steps=" + "9" * 5000], "total_steps: expected int of at most 2,147,483,647; got '99999"),
    (["total_steps=3000000000"], "total_steps: must be in [1, 2147483647]"),
    (["seed=99999999999999999999"], "seed: must be in [0, 4294967295]"),
    (["seed=4294967296"], "seed: must be in [0, 4294967295]"),  # PRNGKey(2**32) would repeat seed=0
    (["seed=4294967295", "num_seeds=2"], "seed: seed + num_seeds - 1 must be at most 4294967295"),
    (["preset=none", "env=pendulum", "num_envs=100000000", "buffer_size=100000000"],
     "num_envs: the run needs"),
]


@pytest.mark.parametrize("args,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line_naming_the_key(args, message, tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(args + [f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    assert message in err, err
    assert not run_dir.exists()


def test_warp_physics_without_warp_installed_exits_2_saying_what_to_install(tmp_path, capsys):
    from apaa_jax.envs.physics import warp_missing
    if warp_missing() is None:
        pytest.skip("warp-lang is installed here")
    run_dir = tmp_path / "run"
    assert main(["env=hopper", "physics=warp", f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == 'error: physics: warp needs NVIDIA\'s warp-lang, which is not installed: pip install -e ".[warp]"'
    assert not run_dir.exists()


def test_buffers_too_large_for_the_device_exit_2_before_writing(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["env=pendulum", "buffer_size=1000000000", "num_seeds=100", f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err
    assert "buffer_size: replay buffers need" in err and "num_seeds" in err
    assert not run_dir.exists()


def test_an_existing_run_dir_is_refused_and_left_untouched(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.jsonl").write_text("keep me\n")
    assert main(["env=pendulum", f"run_dir={run_dir}"]) == 2
    assert "overwrite=true" in capsys.readouterr().err
    assert (run_dir / "metrics.jsonl").read_text() == "keep me\n"
    assert sorted(p.name for p in run_dir.iterdir()) == ["metrics.jsonl"]


def test_the_process_exit_code_is_2():
    proc = subprocess.run([sys.executable, "-m", "apaa_jax.train", "agent.beta=2"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("error: agent.beta")


def bare_defaults() -> dict[str, str]:
    """Every config key with its field's default as the help table prints it (a tuple comma-joined), in field
    order, the agent section's keys where it sits (every registered algorithm's config's fields, each once, in the
    order of registration, valued by the first config holding it): read off the dataclasses themselves."""
    def shown(value):
        return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)

    keys = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name == "agent":
            for name in agents.ALGORITHMS:
                for g in dataclasses.fields(agents.algorithm(name).config):
                    keys.setdefault(f"agent.{g.name}", shown(g.default))
        else:
            keys[f.name] = shown(f.default)
    return keys


def test_help_lists_every_key_with_its_default(capsys):
    """One row per key, named whole (``seed`` is not found inside ``num_seeds``), in field order; its bare
    column is the field's default and the default preset's column begins with what fast.yaml's ``defaults``
    set (read from the file)."""
    from apaa_jax.agents.agent_config import flatten_dotted
    from apaa_jax.config import DEFAULT_PRESET, PRESET_DIR

    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["key", "type"])
    bare_at, preset_at = lines[header].index("bare"), lines[header].index(f"{DEFAULT_PRESET} (default)")
    rows = {line.split()[0]: line for line in lines[header + 1:] if line.startswith("  ") and line.strip()}
    expected = bare_defaults()
    assert list(rows) == list(expected)
    assert list(expected) == [key for key, _, _ in _config_fields()]
    for key, default in expected.items():
        row = rows[key]
        assert row[bare_at:].split(" ")[0] == (default if key != "preset" else "none"), row  # '' for an empty default
    preset = flatten_dotted(yaml.safe_load((PRESET_DIR / f"{DEFAULT_PRESET}.yaml").read_text())["defaults"])
    assert preset and set(preset) <= set(rows)
    for key, value in preset.items():
        assert rows[key][preset_at:].startswith(str(value)), rows[key]
    assert rows["seed"].split()[1:3] == ["int", "0"] and rows["num_seeds"].split()[1:3] == ["int", "1"]
    assert f"Presets: {', '.join(available_presets())}" in out


def test_overrides_presets_and_nested_keys_resolve_in_order():
    cfg = build_config(["preset=paper", "env=humanoid", "agent.alpha=0.2", "total_steps=1e6", "num_seeds=3"])
    assert (cfg.num_seeds, cfg.eval_every, cfg.total_steps, cfg.agent.alpha) == (3, 500, 1_000_000, 0.2)
    assert cfg.agent.hidden_sizes == (256, 256) and cfg.agent.beta == 0.9995  # Table 1
    assert build_config(["preset=paper", "env=pendulum"]).total_steps == 20000  # the preset's env section
    assert build_config(["agent.hidden_sizes=64,64"]).agent.hidden_sizes == (64, 64)


def test_ddpg_and_td3_have_a_target_actor_unless_the_paper_reading_is_asked_for():
    """The algorithm's own values sit over the bare fields and under every preset: DDPG and TD3 get their
    canonical τ_a = 0.005 target actor with any preset but ``paper`` (Table 1's τ_a = 1), and an override wins."""
    from apaa_jax.agents import get_agent
    from apaa_jax.agents.common import target_actor

    for algo in ("ddpg", "td3"):
        assert [build_config([f"algo={algo}", f"preset={p}"]).agent.tau_actor for p in ("fast", "none", "paper")] == [
            0.005, 0.005, 1.0]
        assert build_config([f"algo={algo}", "agent.tau_actor=1"]).agent.tau_actor == 1.0
        cfg = build_config([f"algo={algo}", "preset=none", "agent.hidden_sizes=8"]).agent
        state = get_agent(algo).init(jax.random.PRNGKey(0), 3, 1, cfg)
        assert jax.tree.leaves(state.target_actor_params) and target_actor(state) is state.target_actor_params
    assert {build_config([f"algo={algo}"]).agent.tau_actor for algo in ("apaa", "sac", "sac_t", "brac")} == {1.0}


def test_a_presets_algorithm_section_applies_to_that_algorithm_only(tmp_path, monkeypatch):
    """defaults < algos[algo] < envs[env] < envs[env].algos[algo] < overrides: the fast preset starts
    SAC-t at Brax's α = 1 and leaves APAA's fixed α = 0.1 (the paper's) alone; a preset of one's own
    layers its env section over its algorithm section, and that env's own algorithm section over both."""
    from apaa_jax.config import build

    assert build_config(["preset=fast", "algo=sac_t"]).agent.alpha == 1.0
    assert build_config(["preset=fast", "algo=apaa"]).agent.alpha == 0.1
    assert build_config(["preset=fast", "algo=sac_t", "agent.alpha=0.3"]).agent.alpha == 0.3
    (tmp_path / "mine.yaml").write_text("defaults: {batch_size: 64}\nalgos: {sac: {batch_size: 32, total_steps: 7}}\n"
                                        "envs: {hopper: {batch_size: 16, algos: {sac: {warmup_steps: 5}}}}\n")
    monkeypatch.setattr(build, "PRESET_DIR", tmp_path)  # the module that reads the presets
    assert build_config(["preset=mine", "algo=sac", "env=ant"]).batch_size == 32
    on_hopper = build_config(["preset=mine", "algo=sac", "env=hopper"])
    assert (on_hopper.batch_size, on_hopper.total_steps, on_hopper.warmup_steps) == (16, 7, 5)  # env after algo
    assert build_config(["preset=mine", "algo=td3", "env=hopper"]).warmup_steps == TrainConfig().warmup_steps
    assert build_config(["preset=mine", "algo=td3", "env=ant"]).batch_size == 64
    (tmp_path / "typo.yaml").write_text("algos: {sacc: {batch_size: 32}}\n")
    with pytest.raises(ConfigError, match="typo.yaml's algos section names 'sacc'; allowed: .*sac_t"):
        build_config(["preset=typo"])
    (tmp_path / "typo2.yaml").write_text("envs: {hopper: {algos: {tdd3: {batch_size: 32}}}}\n")
    with pytest.raises(ConfigError, match="typo2.yaml's envs.hopper.algos section names 'tdd3'"):
        build_config(["preset=typo2"])


def test_a_successful_run_writes_the_documented_layout(tmp_path):
    run_dir = tmp_path / "run"
    args = ["preset=none", "env=pendulum", "total_steps=200", "warmup_steps=100", "eval_every=100", "eval_episodes=2",
            "agent.hidden_sizes=16,16", "batch_size=32", "buffer_size=1000", f"run_dir={run_dir}"]
    assert main(args) == 0
    names = sorted(p.name for p in run_dir.iterdir())
    assert {"config.yaml", "metrics.jsonl", "tensorboard"} <= set(names)
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == 2
    assert any((run_dir / "tensorboard").iterdir())


@pytest.mark.parametrize("key", ["run_dir", "resume"])
def test_a_path_too_long_for_the_filesystem_exits_2(key, tmp_path, capsys):
    assert main(["preset=none", "env=pendulum", f"{key}={tmp_path / ('x' * 5000)}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {key}: a path of at most 4,095 bytes") and "\n" not in err
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- python -m apaa_jax.evaluate


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    """A one-epoch pendulum run with its checkpoint (to evaluate; none of the tests may change it)."""
    from apaa_jax.runs.loop import train

    run_dir = tmp_path_factory.mktemp("evaluate") / "run"
    train(build_config(["preset=none", "env=pendulum", "agent.hidden_sizes=16,16", "batch_size=32", "buffer_size=1000",
                        "total_steps=200", "eval_every=200", "eval_episodes=2", "warmup_steps=100", "tensorboard=false"]),
          run_dir=run_dir, progress=False)
    return run_dir


EVALUATE_BAD = [
    ([], "run_dir: expected run_dir=DIR [episodes=N]"),
    (["episodes=3"], "run_dir: expected run_dir=DIR [episodes=N]"),
    (["run_dir={run}", "seed=1"], "seed: expected run_dir=DIR [episodes=N]"),
    (["run_dir"], "'run_dir': overrides are key=value (see --help for the keys)"),
    (["run_dir={run}", "episodes=ten"], "episodes: expected an integer, got 'ten'"),
    (["run_dir={run}", "episodes=2.5"], "episodes: expected an integer, got '2.5'"),
    (["run_dir={run}", "episodes="], "episodes: expected an integer, got ''"),
    (["run_dir={run}", "episodes=0"], "episodes: must be at least 1; got 0"),
    (["run_dir={run}", "episodes=-3"], "episodes: must be at least 1; got -3"),
    (["run_dir={empty}"], "run_dir: {empty} holds no config.yaml, so it is not a run directory"),
    (["run_dir={empty}/missing"], "run_dir: {empty}/missing holds no config.yaml, so it is not a run directory"),
]


@pytest.mark.parametrize("args,message", EVALUATE_BAD, ids=[" ".join(a) or "no arguments" for a, _ in EVALUATE_BAD])
def test_evaluate_refuses_bad_input_in_one_line_naming_the_key(args, message, pendulum_run, tmp_path, capsys):
    from apaa_jax.evaluate import main as evaluate_main

    empty = tmp_path / "empty"
    empty.mkdir()
    fill = dict(run=pendulum_run, empty=empty)
    before = sorted(str(p) for p in pendulum_run.rglob("*"))
    assert evaluate_main([a.format(**fill) for a in args]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err == f"error: {message.format(**fill)}", err
    assert captured.out == "" and sorted(str(p) for p in pendulum_run.rglob("*")) == before
