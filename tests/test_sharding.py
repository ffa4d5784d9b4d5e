"""The seed axis over several devices (4 forced CPU devices) and over two processes (jax.distributed).

Both need a fresh JAX process (the device count is fixed when JAX starts), so each runs in a
subprocess: a script below trains the same small pendulum config with 4 seeds on 4 devices
and on 1 device (``devices=0``) and reports what it saw as JSON; two processes under
``jax.distributed`` (coordinator on 127.0.0.1, JAX's gloo CPU collectives) train 2 seeds.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

ARGS = ["preset=none", "env=pendulum", "agent.hidden_sizes=32,32", "batch_size=64", "buffer_size=2000", "eval_episodes=2",
        "tensorboard=false", "total_steps=600", "warmup_steps=200", "eval_every=200", "checkpoint_every=400"]

FOUR_DEVICES = r"""
import json, sys
import jax, numpy as np
from apaa_jax.config import build_config
from apaa_jax.runs.loop import train

args = json.loads(sys.argv[1])
spread = train(build_config(args + ["num_seeds=4"]), write=False, progress=False)
alone = train(build_config(args + ["num_seeds=4", "devices=0"]), write=False, progress=False)
buffer = spread.state.buffer.data.obs
leaves = lambda r: [np.asarray(x, np.float64) for x in jax.tree.leaves((r.state.agent.actor_params,
                                                                          r.state.agent.critic_params))]
print(json.dumps(dict(
    devices=len(jax.devices()),
    spread_devices=sorted(d.id for d in buffer.sharding.device_set),
    spread_shards=sorted([s.device.id, list(s.data.shape)] for s in buffer.addressable_shards),
    alone_devices=sorted(d.id for d in alone.state.buffer.data.obs.sharding.device_set),
    buffer_shape=list(buffer.shape),
    returns=dict(spread=[r["eval_return"] for r in spread.rows], alone=[r["eval_return"] for r in alone.rows]),
    max_param_diff=max(float(np.max(np.abs(a - b))) for a, b in zip(leaves(spread), leaves(alone))),
    max_param=max(float(np.max(np.abs(a))) for a in leaves(alone)),
    traces=[spread.trainer.trace_counts, alone.trainer.trace_counts],
)))
"""


def _env(**extra) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") or k.startswith("JAX_COMPILATION")
           or k.startswith("JAX_PERSISTENT")}
    return {**env, "JAX_PLATFORMS": "cpu", **extra}


@pytest.fixture(scope="module")
def four_devices() -> dict:
    proc = subprocess.run([sys.executable, "-c", FOUR_DEVICES, json.dumps(ARGS)], capture_output=True, text=True,
                          timeout=900, env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=4"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_each_device_holds_a_quarter_of_the_seeds(four_devices):
    assert four_devices["devices"] == 4
    assert four_devices["spread_devices"] == [0, 1, 2, 3]
    seeds, capacity, obs = four_devices["buffer_shape"]
    assert (seeds, capacity) == (4, 2000)
    assert four_devices["spread_shards"] == [[d, [1, capacity, obs]] for d in range(4)]
    assert four_devices["alone_devices"] == [0]
    assert four_devices["traces"] == [{"run_epoch": 1, "evaluate": 1}] * 2


def test_four_seeds_on_four_devices_equal_them_on_one(four_devices):
    """Same numbers up to float rounding: per device XLA runs 1 seed instead of 4 at once, so its
    CPU kernels may round differently. Adam turns a rounding-level gradient difference into up to
    one learning rate (3e-4) per step, so after 400 steps parameters may differ by ~1e-3 to 1e-2
    (a real divergence — a seed trained on another seed's data — moves them by O(0.1-1))."""
    returns = four_devices["returns"]
    np.testing.assert_allclose(returns["spread"], returns["alone"], rtol=2e-3)
    assert four_devices["max_param_diff"] <= 1e-2


def test_seeds_that_do_not_split_evenly_are_refused(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "apaa_jax.train", *ARGS, "num_seeds=3", f"run_dir={run_dir}"],
                          capture_output=True, text=True, timeout=300,
                          env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=4"))
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "num_seeds: 3 seeds cannot be split evenly over 4 devices" in lines[0]
    assert not run_dir.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_train_two_seeds_into_one_run(four_devices, tmp_path):
    run_dir = tmp_path / "run"
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, "-m", "apaa_jax.train", *ARGS, "num_seeds=2", f"run_dir={run_dir}"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=_env(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES="2",
                                       JAX_PROCESS_ID=str(i)))
             for i in range(2)]
    outputs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outputs):
        assert p.returncode == 0, err[-3000:]
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [200, 400, 600]
    assert all(len(r["eval_return"]) == 2 for r in rows)
    # Seeds 0 and 1 of the 4-seed run of the same config (seed i is the same alone or among others), up to
    # float rounding, which 600 steps of training amplify to a few tenths of a percent of a return; another
    # seed's return differs by tens of percent.
    want = np.asarray(four_devices["returns"]["alone"])[:, :2]
    np.testing.assert_allclose([r["eval_return"] for r in rows], want, rtol=1e-2)
    for i in range(2):  # each process's own log: only its own seed
        shard = [json.loads(line) for line in (run_dir / "process_logs" / f"process-{i}.jsonl").read_text().splitlines()]
        assert [s["seeds"] for s in shard] == [[i]] * 3
        assert [s["eval_return"][0] for s in shard] == [r["eval_return"][i] for r in rows]
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["400", "600"]
