"""Plugins: an algorithm and a task registered by a user's module (one module, one register call each) are
found by a fresh ``python -m apaa_jax.train`` once ``plugins=`` names the module: listed by ``--help``,
trained, and resumed exactly in another fresh process that reads the module from the run's config.yaml;
``apaa_jax.evaluate`` loads the run the same way. A plugin that cannot be imported is one line, exit 2,
nothing written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from apaa_jax.config import ConfigError, build_config
from apaa_jax.config.plugins import plugin_names

TESTS = Path(__file__).parent
ALGO, TASK = "lab_sac", "lab_point"
PLUGIN = textwrap.dedent(f'''
    """A lab's own algorithm and task, registered on import."""
    import mean_penalised_sac
    import point_mass

    from apaa_jax.agents import Algorithm, register
    from apaa_jax.envs import EnvSpec, register_env

    register(Algorithm("{ALGO}", mean_penalised_sac.MEAN_PENALISED_SAC, config=mean_penalised_sac.MeanPenaltyConfig,
                       label="the lab's SAC"))
    register_env(EnvSpec("{TASK}", point_mass.PointMass, action_size=2, episode_length=50,
                         description="the lab's point mass"))
''')
# A tiny run of the plugin's algorithm on the plugin's task: 3 epochs, a checkpoint after each.
RUN = ["preset=none", f"algo={ALGO}", f"env={TASK}", "num_envs=2", "warmup_steps=40", "eval_every=40",
       "eval_episodes=2", "batch_size=16", "buffer_size=1000", "agent.hidden_sizes=16,16", "tensorboard=false",
       "checkpoint_every=40"]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A folder holding the plugin module ``lab_plugin``, and the environment of a process that finds it
    (and the test modules it imports) on its Python path."""
    folder = tmp_path_factory.mktemp("lab")
    (folder / "lab_plugin.py").write_text(PLUGIN)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(folder), str(TESTS), os.environ.get("PYTHONPATH", "")]))
    return env


def _cli(module, args, env):
    return subprocess.run([sys.executable, "-m", module, *args], env=env, capture_output=True, text=True,
                          timeout=600)


def _rows(run_dir):
    """metrics.jsonl without the wall-clock and throughput fields."""
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s" and not k.endswith("_per_s")}
            for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_help_of_a_fresh_process_lists_the_plugins_algorithm_and_task_and_their_keys(lab):
    out = _cli("apaa_jax.train", ["plugins=lab_plugin", f"algo={ALGO}", "--help"], lab)
    assert out.returncode == 0, out.stderr
    algorithms = next(line for line in out.stdout.splitlines() if line.startswith("Algorithms: "))
    assert algorithms.endswith(f", {ALGO}")
    assert any(line.split()[:5] == [TASK, "|A|", "=", "2", "50"] for line in out.stdout.splitlines())
    assert any(line.split()[:1] == ["agent.mean_penalty"] for line in out.stdout.splitlines())
    without = _cli("apaa_jax.train", [f"algo={ALGO}", "--help"], lab)  # a fresh process knows nothing of it
    assert without.returncode == 2 and without.stderr.strip().startswith(f"error: algo: unknown algorithm '{ALGO}'")


def test_a_plugins_run_trains_and_resumes_exactly_in_fresh_processes(lab, tmp_path):
    whole, part = tmp_path / "whole", tmp_path / "part"
    done = _cli("apaa_jax.train", ["plugins=lab_plugin", *RUN, "total_steps=120", f"run_dir={whole}"], lab)
    assert done.returncode == 0, done.stderr
    assert yaml.safe_load((whole / "config.yaml").read_text())["plugins"] == ["lab_plugin"]
    first = _cli("apaa_jax.train", ["plugins=lab_plugin", *RUN, "total_steps=80", f"run_dir={part}"], lab)
    assert first.returncode == 0, first.stderr
    # resume= names no plugin: the run's config.yaml does
    resumed = _cli("apaa_jax.train", [f"resume={part}", "total_steps=120"], lab)
    assert resumed.returncode == 0, resumed.stderr
    assert len(_rows(whole)) == 3 and _rows(part) == _rows(whole)
    assert all("mean_penalty" in row for row in _rows(whole))  # the plugin's learner ran, with its own metric
    evaluated = _cli("apaa_jax.evaluate", [f"run_dir={whole}", "episodes=2"], lab)
    assert evaluated.returncode == 0, evaluated.stderr


def test_a_plugin_that_cannot_be_imported_is_one_line_exit_2_and_nothing_written(lab, tmp_path):
    run_dir = tmp_path / "run"
    out = _cli("apaa_jax.train", ["plugins=lab_plugin,no_such_lab", *RUN, f"run_dir={run_dir}"], lab)
    assert out.returncode == 2 and not run_dir.exists()
    assert out.stderr.strip().splitlines() == [
        "error: plugins: no module named 'no_such_lab' on the Python path (PYTHONPATH, or an installed package)"]


def test_plugin_names_are_checked_and_a_failing_import_names_its_plugin(tmp_path, monkeypatch):
    assert plugin_names("a.b, c") == ("a.b", "c") and plugin_names("") == () and plugin_names(["x"]) == ("x",)
    with pytest.raises(ConfigError, match=r"^plugins: 'my-lab' is not a module name"):
        build_config(["plugins=my-lab"])
    (tmp_path / "broken_lab.py").write_text("import no_such_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match=r"^plugins: importing 'broken_lab' failed: ModuleNotFoundError: "
                                          r"No module named 'no_such_dependency'$"):
        build_config(["plugins=broken_lab"])
    assert build_config(["plugins=json"]).plugins == ("json",)
