"""Each of the five Brax/MJX tasks runs a few hundred steps end to end on CPU (one compile each),
writing its run directory, and its final checkpoint restores to the final state. The hopper run is
the session's tiny hopper (conftest), which render's tests use too; walker2d's runs with the paper
preset's line-search cap (``ls_iterations=4``), which must reach the simulator."""

import jax
import numpy as np
import pytest

from apaa_jax.runs.resume import restore_newest
from conftest import TINY_TASK, train_tiny_task

TASKS = ["ant", "halfcheetah", "hopper", "walker2d", "humanoid"]


@pytest.mark.parametrize("env", TASKS)
def test_task_trains_end_to_end(env, tmp_path, request):
    overrides = {"ls_iterations": 4} if env == "walker2d" else {}
    run = request.getfixturevalue("tiny_hopper") if env == "hopper" else train_tiny_task(env, tmp_path / "run", **overrides)
    result = run.result
    assert result.trainer.cfg.env == env
    own = {"ant": 4, "humanoid": 4}.get(env, 50)  # Brax sets 4 for these; the others keep MuJoCo's 50
    assert result.trainer.env.env.sys.opt.ls_iterations == overrides.get("ls_iterations", own)
    assert [r["env_steps"] for r in result.rows] == [TINY_TASK["eval_every"], TINY_TASK["total_steps"]]
    last = result.rows[-1]
    assert last["learning_iterations"] == 50
    assert np.isfinite(last["critic_loss"]) and np.isfinite(last["eval_return_mean"])
    assert run.trace_counts == {"run_epoch": 1, "evaluate": 1}
    # MJX states hold zero-size arrays, which orbax cannot save as such: the checkpoint must round-trip
    restored, meta = restore_newest(result.run_dir, result.trainer)
    assert meta["env_steps"] == 200
    for a, b in zip(jax.tree.leaves(result.state), jax.tree.leaves(restored)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
