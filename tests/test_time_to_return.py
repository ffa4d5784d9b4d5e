"""experiments/time_to_return.py: what one of our runs records at each evaluation (a short real run on
the cheap env). Its table's first-hit rule and its plots are tests/test_plots.py's."""

import json
import time

import numpy as np
from conftest import load_experiment

TINY_FAST = ["num_envs=2", "updates_per_step=1", "batch_size=64", "buffer_size=5000", "warmup_steps=100",
             "eval_every=200", "eval_episodes=2", "agent.hidden_sizes=32,32", "tensorboard=false",
             "agent.discount=0.9"]  # γ^h < 0.01 within pendulum's 200 steps, so the value bias has steps (SPEC §7)


def test_each_of_our_points_keeps_the_learners_figures_of_its_metrics_row():
    """Our runs write no run directory, so a point carries the metrics row's scalars: a wall-clock run that
    rises and falls then says what Γ, Λ and the value bias did."""
    script = load_experiment("time_to_return")
    points = script.ours("pendulum", "apaa", budget_s=1.0, launched=time.time(), overrides=TINY_FAST)
    assert len(points) == 1  # the first epoch always runs; the 1-s budget stops the run after it
    (point,) = points
    assert point["env_steps"] == 200 and np.isfinite(point["eval_return"]) and point["wall_s"] > 0
    learner = point["learner"]
    assert {"value_bias_mean", "gate", "lam", "k", "q", "critic_loss", "actor_loss", "logp"} <= set(learner)
    assert all(isinstance(v, float) and np.isfinite(v) for v in learner.values()), learner
    assert not {"wall_s", "eval_return_mean", "env_steps"} & set(learner)  # the point's own fields stay single
    assert 0.0 <= learner["gate"] <= 1.0 and 0.0 < learner["k"] < 1.0
    assert json.loads(json.dumps(points)) == points  # what the JSON file and the child's RESULT line carry
