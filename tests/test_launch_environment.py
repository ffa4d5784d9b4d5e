"""What the command line reads from its environment before it trains: the persistent compilation cache
(``apaa_jax.runs.compile_cache``) and a multi-process launch (``apaa_jax.runs.distributed``).

The suite sets ``JAX_COMPILATION_CACHE_DIR`` for every process (conftest), which makes
``enable_persistent_cache`` return at its first line; its own branches run here in a fresh process
without that variable. ``initialize_from_env`` takes the environment as an argument, so its branches
run in this process with ``jax.distributed.initialize`` replaced; the bad variables also go through
the CLI end to end.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest

from apaa_jax.runs import distributed
from apaa_jax.config import ConfigError
from apaa_jax.train import main as train_main

# --------------------------------------------------------------------------- the compilation cache

CACHE_BRANCHES = r"""
import json, os, sys
import jax
import jax.numpy as jnp
from apaa_jax.runs import compile_cache

def config():
    return [jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs]

def reset():
    jax.config.update("jax_compilation_cache_dir", None)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

out = {"default_dir": str(compile_cache.DEFAULT_DIR)}
for name, env in json.loads(sys.argv[1]).items():
    reset()
    out[name] = [compile_cache.enable_persistent_cache(env), config()]
reset()
chosen = compile_cache.enable_persistent_cache()  # os.environ: APAA_JAX_CACHE_DIR set, JAX's unset
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # so that this small program is kept
jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((8, 8))).block_until_ready()
out["environ"] = [chosen, sorted(os.listdir(chosen))]
print(json.dumps(out))
"""


def test_the_compile_cache_takes_the_projects_directory_unless_told_otherwise(tmp_path):
    """Each branch of ``enable_persistent_cache`` in a process of its own (no JAX_COMPILATION_CACHE_DIR):
    the default directory under the home, APAA_JAX_CACHE_DIR, its off values, JAX's own variable first,
    and a directory that cannot be made (under a file) running without the cache; and a program compiled
    after it is written into the chosen directory."""
    home, blocker = tmp_path / "home", tmp_path / "a-file"
    home.mkdir()
    blocker.write_text("not a directory")
    chosen = tmp_path / "cache"
    branches = {
        "default": {},
        "chosen": {"APAA_JAX_CACHE_DIR": str(tmp_path / "mine")},
        **{f"off={value}": {"APAA_JAX_CACHE_DIR": value} for value in ("off", "0", "false", "none", "", "OFF")},
        "jax_first": {"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax"), "APAA_JAX_CACHE_DIR": str(tmp_path / "x")},
        "unmakeable": {"APAA_JAX_CACHE_DIR": str(blocker / "cache")},
    }
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(HOME=str(home), APAA_JAX_CACHE_DIR=str(chosen))
    proc = subprocess.run([sys.executable, "-c", CACHE_BRANCHES, json.dumps(branches)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    default = home / ".cache" / "apaa_jax" / "xla"
    assert out["default_dir"] == str(default)
    assert out["default"] == [str(default), [str(default), 1.0]] and default.is_dir()
    assert out["chosen"] == [str(tmp_path / "mine"), [str(tmp_path / "mine"), 1.0]]
    for value in ("off", "0", "false", "none", "", "OFF"):
        assert out[f"off={value}"] == [None, [None, 0.0]], value  # JAX's config left alone
    assert out["jax_first"] == [str(tmp_path / "jax"), [None, 0.0]]  # JAX reads its own variable itself
    assert not (tmp_path / "x").exists()
    assert out["unmakeable"] == [None, [None, 0.0]]
    assert out["environ"][0] == str(chosen) and out["environ"][1]  # the compiled program is in the cache


# --------------------------------------------------------------------------- a multi-process launch


@pytest.fixture
def joins(monkeypatch):
    """``jax.distributed.initialize`` replaced: the keyword arguments of each call, in order."""
    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kwargs: calls.append(kwargs))
    return calls


def test_no_launch_variables_is_one_process(joins):
    assert distributed.initialize_from_env({}) is False
    assert distributed.initialize_from_env({"JAX_DISTRIBUTED": ""}) is False
    assert joins == []


def test_a_launch_of_one_process_needs_no_runtime(joins):
    env = {"JAX_NUM_PROCESSES": "1", "JAX_PROCESS_ID": "0", "JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234"}
    assert distributed.initialize_from_env(env) is False and joins == []


def test_a_launch_of_several_processes_joins_with_its_three_values(joins):
    env = {"JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3", "JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234"}
    assert distributed.initialize_from_env(env) is True
    assert joins == [dict(coordinator_address="10.0.0.1:1234", num_processes=4, process_id=3)]


@pytest.mark.parametrize("value", ["auto", "AUTO", " auto "])
def test_jax_distributed_auto_lets_jax_detect_the_cluster(value, joins):
    assert distributed.initialize_from_env({"JAX_DISTRIBUTED": value, "JAX_NUM_PROCESSES": "ignored"}) is True
    assert joins == [{}]  # JAX reads the cluster (SLURM, Cloud TPU, ...) itself


BAD_LAUNCHES = [
    ({"JAX_NUM_PROCESSES": "two"}, "JAX_NUM_PROCESSES: a multi-process launch needs JAX_NUM_PROCESSES as an integer "
                                   "(got 'two')"),
    ({"JAX_NUM_PROCESSES": "2"}, "JAX_PROCESS_ID: a multi-process launch needs JAX_PROCESS_ID as an integer (got None)"),
    ({"JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"}, "JAX_PROCESS_ID: must be in [0, 1]; got 2"),
    ({"JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "-1"}, "JAX_PROCESS_ID: must be in [0, 1]; got -1"),
    ({"JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"},
     "JAX_COORDINATOR_ADDRESS: a multi-process launch needs host:port of process 0"),
    ({"JAX_DISTRIBUTED": "yes"}, "JAX_DISTRIBUTED: expected auto (a cluster JAX detects by itself) or unset; got 'yes'"),
]


@pytest.mark.parametrize("env,message", BAD_LAUNCHES, ids=[",".join(env) + "=" + ",".join(env.values())
                                                          for env, _ in BAD_LAUNCHES])
def test_a_bad_launch_variable_is_named_in_one_error(env, message, joins):
    with pytest.raises(ConfigError) as error:
        distributed.initialize_from_env(env)
    assert str(error.value).startswith(message) and "\n" not in str(error.value)
    assert joins == []


def test_a_bad_launch_exits_2_naming_the_variable_before_writing(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("JAX_NUM_PROCESSES", "two")
    run_dir = tmp_path / "run"
    assert train_main(["preset=none", "env=pendulum", f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: JAX_NUM_PROCESSES: ") and "\n" not in err
    assert not run_dir.exists()


def test_jax_distributed_auto_off_a_cluster_exits_2_saying_what_to_set(tmp_path):
    """JAX's own detection for real, in a process of its own: this machine is no cluster JAX knows."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COORDINATOR", "JAX_NUM_PROC", "JAX_PROCESS",
                                                                    "SLURM_", "OMPI_", "TPU_"))}
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "apaa_jax.train", "preset=none", "env=pendulum", f"run_dir={run_dir}"],
                          env={**env, "JAX_DISTRIBUTED": "auto"}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-3000:]
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("error: JAX_DISTRIBUTED: auto found no cluster that JAX detects (") and "Traceback" not in proc.stderr
    assert "JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID" in line
    assert not run_dir.exists()
