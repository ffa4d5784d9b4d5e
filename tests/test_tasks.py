"""Each of the five Brax/MJX tasks runs a few hundred steps end to end on CPU (one compile each),
writing its run directory, and its final checkpoint restores to the final state."""

import jax
import numpy as np
import pytest

from apaa_jax.checkpoint import Checkpoints
from apaa_jax.config import build_config
from apaa_jax.loop import train

TASKS = ["ant", "halfcheetah", "hopper", "walker2d", "humanoid"]


@pytest.mark.parametrize("env", TASKS)
def test_task_trains_end_to_end(env, tmp_path):
    cfg = build_config({"env": env, "num_envs": 2, "total_steps": 200, "warmup_steps": 100, "eval_every": 100,
                        "eval_episodes": 2, "episode_length": 50, "batch_size": 32, "buffer_size": 1000,
                        "tensorboard": False, "agent.hidden_sizes": "32,32"})
    result = train(cfg, run_dir=tmp_path / "run", progress=False)
    assert [r["env_steps"] for r in result.rows] == [100, 200]
    last = result.rows[-1]
    assert last["learning_iterations"] == 50
    assert np.isfinite(last["critic_loss"]) and np.isfinite(last["eval_return_mean"])
    assert result.trainer.trace_counts == {"run_epoch": 1, "evaluate": 1}
    # MJX states hold zero-size arrays, which orbax cannot save as such: the checkpoint must round-trip
    restored, meta = Checkpoints(result.run_dir, write=False).restore_newest(result.trainer)
    assert meta["env_steps"] == 200
    for a, b in zip(jax.tree.leaves(result.state), jax.tree.leaves(restored)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
