"""The answer's protocol (apaa_jax.analysis.answer) and its command (experiments/answer.py): the pilot's score and
winner, the grid's stop rule worked by hand, and the whole tiny protocol end to end on pendulum --
pilot, a grid continued over two commands equal to one uninterrupted grid, status, report, bad input."""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from apaa_jax.analysis import answer, results

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "experiments" / "answer.py"


def _cell(eval_return, env_steps, algo="sac_t"):
    eval_return = np.asarray(eval_return, dtype=float)
    return results.CellResult(env="hopper", algo=algo, seeds=list(range(eval_return.shape[0])),
                              env_steps=np.asarray(env_steps), eval_return=eval_return,
                              value_bias=np.full(eval_return.shape, math.nan), wall_s=np.zeros(len(env_steps)),
                              total_steps=int(env_steps[-1]), config={})


def test_score_at_budget_takes_each_seeds_last_evaluation_inside_the_budget():
    cell = _cell([[1, 2, 3], [10, 20, 30]], [100, 200, 300])
    scores, steps = answer.score_at_budget(cell, [50.0, 120.0, 121.0], budget_s=120.0)
    np.testing.assert_array_equal(scores, [2, 20])
    assert steps == 200
    scores, steps = answer.score_at_budget(cell, [130.0, 140.0, 150.0], budget_s=120.0)
    assert np.isnan(scores).all() and steps == 0


def test_pilot_rows_and_winner_are_chosen_on_the_reference_algorithm():
    # fast: SAC-t seeds score 100, 200, 300 at the budget (IQM of three = their mean, 200); APAA 1,000 each.
    fast = [_cell([[100], [200], [300]], [10]), _cell([[1000], [1000], [1000]], [10], algo="apaa")]
    # throughput: SAC-t 250 each (higher), APAA worse: the winner follows SAC-t, not APAA.
    throughput = [_cell([[250, 999], [250, 999], [250, 999]], [40, 80]), _cell([[0], [0], [0]], [40], algo="apaa")]
    walls = {"fast": {"sac_t": [60.0], "apaa": [60.0]}, "throughput": {"sac_t": [70.0, 300.0], "apaa": [70.0]}}
    rows = answer.pilot_rows({"fast": fast, "throughput": throughput}, walls, budget_s=240.0)
    by = {(r["regime"], r["algo"]): r for r in rows}
    assert by["fast", "sac_t"]["iqm"] == 200 and (by["fast", "sac_t"]["min"], by["fast", "sac_t"]["max"]) == (100, 300)
    assert by["throughput", "sac_t"]["iqm"] == 250  # its second evaluation came at 300 s, past the budget
    assert by["throughput", "sac_t"]["env_steps"] == 40 and by["throughput", "sac_t"]["evaluations"] == 1
    assert by["fast", "apaa"]["iqm"] == 1000 and by["fast", "apaa"]["first_evaluation_s"] == 60
    assert answer.pilot_winner(rows) == "throughput"
    with pytest.raises(ValueError, match="no evaluation of sac_t"):
        answer.pilot_winner([r for r in rows if r["algo"] == "apaa"])


def test_iqm_curve_and_flattened_by_hand():
    # Four seeds: the IQM is the mean of the middle two.
    np.testing.assert_allclose(answer.iqm_curve([[0, 10], [1, 20], [2, 30], [100, 40]]), [1.5, 25.0])
    rising = [100, 500, 900, 1300, 1700, 2100]
    assert not answer.flattened(rising)
    flat = [100, 500, 1000, 990, 1000, 960]  # last three 1000, 990 and 960: within 5 % of the best, 1000
    assert answer.flattened(flat)
    assert not answer.flattened([100, 500, 1000, 990, 1000, 940])  # 940 is 6 % below
    assert not answer.flattened([1000, 990, 1000, 960])  # fewer than MIN_EVALS evaluations
    assert answer.flattened([-200, -150, -100, -104, -101])  # negative returns: within 5 % of |best|


# --------------------------------------------------------------------------- the command, end to end


TINY = ["--tasks", "pendulum", "--algos", "apaa,sac_t", "--seeds", "2", "--pilot-seeds", "2", "--regimes", "fast",
        "--budget-s", "3600", "--set", "total_steps=2048", "eval_every=512", "num_envs=4", "warmup_steps=256",
        "updates_per_step=1", "batch_size=64", "buffer_size=4096", "agent.hidden_sizes=32,32", "eval_episodes=2",
        "buffer_bias_states=16"]


def run(*args, cwd=REPO):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p),
           "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, str(SCRIPT), *args], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=900)


def test_the_tiny_protocol_pilot_then_a_grid_over_two_commands_equal_to_one(tmp_path):
    work, out, committed = tmp_path / "work", tmp_path / "out", tmp_path / "committed"
    # Command 1: the pilot (one regime here), then the grid's first command, ended after 2 epochs of 4 (a stop
    # asked at an epoch's row takes effect at the end of the next epoch, as a signal's does).
    first = run("--next", "--time-limit", "8000", "--work", str(work), "--out", str(out), "--results-root",
                str(committed), "--stop-after-epochs", "1", *TINY)
    assert first.returncode == 75, first.stdout + first.stderr
    pilot = json.loads((out / "pilot" / "pendulum" / "pilot.json").read_text())
    assert pilot["winner"] == "fast" and pilot["budget_s"] == 3600 and pilot["seeds"] == 2
    assert {(r["regime"], r["algo"]) for r in pilot["rows"]} == {("fast", "apaa"), ("fast", "sac_t")}
    for row in pilot["rows"]:  # the pilot's runs ended at total_steps, well inside the budget: 4 evaluations
        assert row["evaluations"] == 4 and row["env_steps"] == 2048 and len(row["scores"]) == 2
    assert "**fast**, is the task's default" in (out / "pilot" / "pendulum" / "pilot.md").read_text()
    task = json.loads((out / "answer" / "pendulum" / "task.json").read_text())
    assert task["status"] == "unfinished" and len(task["calls"]) == 1 and task["preset"] == "fast"
    assert "unfinished" in run("--status", "--work", str(work), "--results-root", str(committed), *TINY).stdout

    # Command 2 continues the grid from the checkpoints in --work to its end.
    second = run("--next", "--time-limit", "8000", "--work", str(work), "--out", str(out), "--results-root",
                 str(committed), *TINY)
    assert second.returncode == 0, second.stdout + second.stderr
    task = json.loads((out / "answer" / "pendulum" / "task.json").read_text())
    assert task["status"] == "finished" and [c["env_steps"] for c in task["calls"]] == [1024, 2048]

    # One uninterrupted grid from the same pilot gives the same curves, bit for bit.
    alone_work, alone_out = tmp_path / "alone-work", tmp_path / "alone-out"
    (alone_work / "results" / "pilot").mkdir(parents=True)
    (alone_work / "results" / "pilot" / "pendulum").symlink_to(work / "results" / "pilot" / "pendulum")
    alone = run("--next", "--time-limit", "8000", "--work", str(alone_work), "--out", str(alone_out),
                "--results-root", str(committed), *TINY)
    assert alone.returncode == 0, alone.stdout + alone.stderr
    for algo in ("apaa", "sac_t"):
        a = results.read_cell(out / "answer" / "pendulum" / f"pendulum-{algo}.json")
        b = results.read_cell(alone_out / "answer" / "pendulum" / f"pendulum-{algo}.json")
        np.testing.assert_array_equal(a.env_steps, b.env_steps)
        np.testing.assert_array_equal(a.eval_return, b.eval_return)
        assert a.total_steps == 2048 and a.finished
        assert np.isfinite(a.buffer_bias["q"]).all()  # the grid measures the buffer-state bias at every evaluation

    # Once committed, the task is done: --next has nothing left; --report writes the tables and figures.
    (committed / "answer").mkdir(parents=True)
    os.rename(out / "answer" / "pendulum", committed / "answer" / "pendulum")
    (committed / "pilot").mkdir()
    os.rename(out / "pilot" / "pendulum", committed / "pilot" / "pendulum")
    done = run("--next", "--time-limit", "8000", "--work", str(tmp_path / "empty"), "--results-root",
               str(committed), *TINY)
    assert done.returncode == 0 and "every task of the answer is done" in done.stdout, done.stdout + done.stderr
    reported = run("--report", "--results-root", str(committed), *TINY)
    assert reported.returncode == 0, reported.stderr
    assert "every cell reached total_steps" in reported.stdout
    for name in ("table_iqm.md", "table_returns.md", "fig2_learning_curves.png", "fig5_q_estimate.png"):
        assert (committed / "answer" / "pendulum" / name).is_file(), name


def test_a_pilot_spans_commands_one_arm_each_on_one_card(tmp_path):
    committed = tmp_path / "committed"
    # Command 1: the fast arm alone (--pilot-only: no grid follows); committed without its one-arm table.
    first = run("--next", "--pilot-only", "--time-limit", "8000", "--work", str(tmp_path / "w1"), "--out",
                str(committed), "--results-root", str(committed), *TINY)
    assert first.returncode == 0 and "every task's pilot is done" in first.stdout, first.stdout + first.stderr
    arm = committed / "pilot" / "pendulum" / "fast"
    (committed / "pilot" / "pendulum" / "pilot.json").unlink()
    launch = (arm / "launch.json").read_bytes()
    assert json.loads(launch)["set"] == TINY[TINY.index("--set") + 1:]
    assert "arm(s) fast run, the table not yet" in run("--status", "--results-root", str(committed), *TINY).stdout

    # A fresh machine: the committed fast arm is kept (not run again), the throughput arm runs, the table has both.
    card_of_fast = results.load_results(arm)[0].device
    spare = tmp_path / "spare"
    shutil.copytree(committed, spare)
    second = run("--next", "--pilot-only", "--time-limit", "8000", "--work", str(tmp_path / "w2"), "--out",
                 str(tmp_path / "out2"), "--results-root", str(committed), *TINY, "--regimes", "fast,throughput")
    assert second.returncode == 0, second.stdout + second.stderr
    assert "pilot: fast kept from" in second.stdout and "pilot: throughput," in second.stdout
    assert "pilot: fast," not in second.stdout
    out = tmp_path / "out2" / "pilot" / "pendulum"
    assert (out / "fast" / "launch.json").read_bytes() == launch
    pilot = json.loads((out / "pilot.json").read_text())
    assert {(r["regime"], r["algo"]) for r in pilot["rows"]} == {
        (g, a) for g in ("fast", "throughput") for a in ("apaa", "sac_t")}

    # An arm from another card: the missing arm is not run here, nothing is written, exit 2.
    for path in (spare / "pilot" / "pendulum" / "fast").glob("pendulum-*.json"):
        path.write_text(path.read_text().replace(json.dumps(card_of_fast), json.dumps("gpu:Another card x1")))
    third = run("--next", "--pilot-only", "--time-limit", "8000", "--work", str(tmp_path / "w3"), "--out",
                str(tmp_path / "out3"), "--results-root", str(spare), *TINY, "--regimes", "fast,throughput")
    assert third.returncode == 2, third.stdout + third.stderr
    assert "one pilot's arms run on one card" in third.stderr
    assert not (tmp_path / "out3" / "pilot" / "pendulum" / "pilot.json").exists()
    assert not (tmp_path / "w3" / "results" / "pilot" / "pendulum" / "throughput" / "launch.json").exists()


@pytest.mark.parametrize("args, message", [
    (["--next"], "--time-limit: required with --next"),
    (["--next", "--time-limit", "60", "--algos", "apaa,nope"], "--algos: unknown nope"),
    (["--next", "--time-limit", "60", "--algos", "apaa,sac"], "--algos: must hold sac_t"),
    (["--next", "--time-limit", "60", "--tasks", "pendulum", "--set", "num_seeds=3"], "num_seeds: set by answer.py"),
    (["--next", "--time-limit", "60", "--tasks", "pendulum", "--set", "batch_size=-1"], "batch_size"),
    (["--next", "--time-limit", "60", "--tasks", "nowhere"], "env: unknown env 'nowhere'"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, args, message):
    proc = run(*args, "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "work").exists() and not (tmp_path / "out").exists()
