"""apaa_jax.studies.time_to_return and its command, experiments/time_to_return.py: what one of our runs
records at each evaluation (a short real run on the cheap env). Its table's first-hit rule and its plots are
tests/test_plots.py's."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np

from apaa_jax.studies import time_to_return as ttr
from experiments import time_to_return as command

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "time_to_return.py"

TINY_FAST = ["num_envs=2", "updates_per_step=1", "batch_size=64", "buffer_size=5000", "warmup_steps=100",
             "eval_every=200", "eval_episodes=2", "agent.hidden_sizes=32,32", "tensorboard=false",
             "agent.discount=0.9"]  # γ^h < 0.01 within pendulum's 200 steps: value bias (docs/algorithm.md#value-bias)


def test_each_of_our_points_keeps_the_learners_figures_of_its_metrics_row():
    """Our runs write no run directory, so a point carries the metrics row's scalars: a wall-clock run that
    rises and falls then says what Γ, Λ and the value bias did."""
    launched = time.time() - 1000.0  # a budget of 1,000 s from a launch 1,000 s ago: spent before the run starts
    points = ttr.ours("pendulum", "apaa", budget_s=1000.0, launched=launched, overrides=TINY_FAST)
    assert len(points) == 1  # the first epoch always runs; the spent budget stops the run after it
    (point,) = points
    assert point["env_steps"] == 200 and np.isfinite(point["eval_return"])
    assert point["wall_s"] >= 1000.0  # counted from the launch, not from the call
    learner = point["learner"]
    assert {"value_bias_mean", "gate", "lam", "k", "q", "critic_loss", "actor_loss", "logp"} <= set(learner)
    assert all(isinstance(v, float) and np.isfinite(v) for v in learner.values()), learner
    assert not {"wall_s", "eval_return_mean", "env_steps"} & set(learner)  # the point's own fields stay single
    assert 0.0 <= learner["gate"] <= 1.0 and 0.0 < learner["k"] < 1.0
    assert json.loads(json.dumps(points)) == points  # what the child's point lines and the JSON file carry


FAKE_CHILD = """
import json, sys, time
print("INFO " + json.dumps(dict(device="fake card", versions={"jax": "0"})), flush=True)
print("a line of a library's own", flush=True)
print(json.dumps({"a library's": "own JSON"}), flush=True)  # not a point: no wall_s, env_steps, eval_return
print("{not JSON at all", flush=True)
for i in range(2):
    print(json.dumps(dict(wall_s=float(i), env_steps=100 * i, eval_return=10.0 * i)), flush=True)
if sys.argv[1] == "hang":
    with open(sys.argv[2], "w") as ready:  # past its budget now: the test's deadline fires on this
        ready.write("past the budget")
    time.sleep(120)  # a Brax run between two evaluations, long past its budget (killed long before)
print("RESULT {}", flush=True)
"""


class DeadlineOnEvent:
    """``threading.Timer`` as ``_run_child`` uses it (``Timer(deadline_s, proc.kill)``, ``start``, ``cancel``),
    fired by an event instead of a clock: when the child writes to the FIFO ``ready`` (after printing its
    evaluations), the moment a real deadline would fall, however slowly the child's interpreter started."""

    def __init__(self, ready):
        self.ready, self.fired, self.cancelled, self.interval = ready, threading.Event(), False, None

    def __call__(self, interval, function):
        self.interval, self.function = interval, function
        self.thread = threading.Thread(target=self._wait_then_fire, daemon=True)
        return self

    def start(self):
        self.thread.start()

    def cancel(self):
        self.cancelled = True

    def _wait_then_fire(self):
        with open(self.ready) as ready:  # blocks until a writer opens it, then reads to its close
            ready.read()
        if not self.cancelled:
            self.fired.set()
            self.function()

    def release(self):
        """End the wait of a timer whose child never wrote (one that finished before its deadline)."""
        with open(self.ready, "w"):
            pass
        self.thread.join()


def test_a_run_past_its_deadline_is_killed_and_keeps_the_evaluations_it_printed(tmp_path, monkeypatch):
    """Brax's runs stop only at an evaluation, which can come minutes past the budget: the parent kills a
    run at budget + grace, and the row keeps what it printed (a call of N runs then fits N x (budget + grace)).
    The deadline's timer is fired by the child's word that it is past its budget, not by a clock."""
    ready = tmp_path / "ready"
    os.mkfifo(ready)
    deadline = DeadlineOnEvent(ready)
    monkeypatch.setattr(ttr, "threading", types.SimpleNamespace(Timer=deadline))
    cut = ttr._run_child([sys.executable, "-c", FAKE_CHILD, "hang", str(ready)], "fake", deadline_s=130.0)
    assert deadline.interval == 130.0 and deadline.fired.is_set()
    assert cut.cut_off and not cut.finished and cut.returncode == -signal.SIGKILL
    assert [p["env_steps"] for p in cut.points] == [0, 100] and cut.info["device"] == "fake card"

    deadline = DeadlineOnEvent(ready)
    monkeypatch.setattr(ttr, "threading", types.SimpleNamespace(Timer=deadline))
    done = ttr._run_child([sys.executable, "-c", FAKE_CHILD, "finish"], "fake", deadline_s=60.0)
    assert deadline.cancelled  # the run ended first: its deadline is called off
    deadline.release()
    assert not deadline.fired.is_set()
    assert done.finished and not done.cut_off and done.returncode == 0 and len(done.points) == 2


def test_a_cut_off_run_is_a_row_of_the_results_file_marked_so(tmp_path, monkeypatch):
    seen = {}

    def fake_run_child(cmd, label, deadline_s=None):
        seen["deadline_s"] = deadline_s
        points = [dict(wall_s=50.0, env_steps=0, eval_return=-3.0), dict(wall_s=140.0, env_steps=9, eval_return=7.0)]
        return ttr.ChildRun(-9, dict(device="fake card", versions={}), points, finished=False, cut_off=True, stderr="")

    monkeypatch.setattr(ttr, "_run_child", fake_run_child)
    out = tmp_path / "ttr.json"
    command.main(["--envs", "hopper", "--runs", "brax_sac", "--budget-s", "100", "--grace-s", "30", "--thresholds", "5",
                  "--out", str(out)])
    assert seen["deadline_s"] == 130.0
    (row,) = json.loads(out.read_text())["results"]
    assert row["cut_off"] == "killed 30 s past the budget (--grace-s)" and row["device"] == "fake card"
    assert row["best_return"] == 7.0 and row["time_to"] == {"5.0": 140.0} and len(row["points"]) == 2


def test_a_whole_run_of_ours_through_the_parent_names_its_card_and_versions(tmp_path):
    """The child's INFO line (card, versions) and RESULT line, end to end: one short pendulum run."""
    out = tmp_path / "ttr.json"
    # A budget of 0 s is spent before the first epoch, which always runs; no deadline (--grace-s -1), so
    # nothing here depends on how long the child takes
    subprocess.run([sys.executable, str(SCRIPT), "--envs", "pendulum", "--runs", "apaa",
                    "--budget-s", "0", "--grace-s", "-1", "--thresholds=-1e9", "--out", str(out), "--set", *TINY_FAST],
                   check=True, capture_output=True, text=True, timeout=600)
    (row,) = json.loads(out.read_text())["results"]
    assert row["device"] == "cpu" and row["versions"]["jax"] and "cut_off" not in row
    assert len(row["points"]) == 1 and row["time_to"]["-1000000000.0"] == row["points"][0]["wall_s"]
