"""What a user sees while a run goes: the compile line, the progress line and its ETA, the
end-of-run summary, the CPU-budget note, a clean overwrite and quiet imports."""

import io
import math
import subprocess
import sys

import pytest

from apaa_jax.runs.logger import ProgressLine


class FakeStream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


class FakeClock:
    def __init__(self, now: float = 100.0):
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_the_progress_line_is_redrawn_in_place_on_a_terminal():
    stream = FakeStream(tty=True)
    bar = ProgressLine(3000, stream=stream, clock=FakeClock())
    assert bar.tty
    for steps in (1000, 2000, 3000):
        bar.update(steps, 500.0, -800.0, train_s=2.0)
    bar.close()
    text = stream.getvalue()
    assert text.count("\r") == 3 and text.startswith("\r") and text.endswith("\n") and text.count("\n") == 1
    assert "3,000/3,000 steps" in text.rsplit("\r", 1)[1]


def test_the_progress_line_is_one_line_per_update_elsewhere():
    stream = FakeStream(tty=False)
    bar = ProgressLine(3000, stream=stream, clock=FakeClock())
    assert not bar.tty
    for steps in (1000, 2000, 3000):
        bar.update(steps, 500.0, None)
    bar.close()
    lines = stream.getvalue().split("\n")
    assert "\r" not in stream.getvalue() and lines[-1] == "" and len(lines) == 4
    assert [line.split()[2] for line in lines[:3]] == ["1,000/3,000", "2,000/3,000", "3,000/3,000"]
    assert lines[0].endswith("return ?")


def test_a_shorter_line_on_a_terminal_covers_the_longer_one_before_it():
    stream = FakeStream(tty=True)
    bar = ProgressLine(10_000, stream=stream, clock=FakeClock())
    bar.update(1000, 123456.0, -1234567.8, train_s=1.0)
    first = stream.getvalue()
    bar.update(2000, 1.0, 1.0)
    second = stream.getvalue()[len(first):]
    assert len(second) >= len(first)


def eta_of(line: str) -> str:
    return line.split("ETA ")[1].split()[0]


def test_the_eta_leaves_the_warm_up_epoch_out():
    """10,000 steps, epochs of 1,000 steps, 400 warm-up steps. Epoch 1 trained in 3 s (compile
    excluded), 600 of its steps learning: 3 s / 600 x 9,000 left = 45 s. Then the clock counts
    from the end of epoch 1: epoch 2 ends 10 s later (slower than epoch 1's 3 s: updates,
    evaluation, logging): 10 s / 1,000 x 8,000 = 80 s; epoch 3 ends 12 s after epoch 2:
    22 s / 2,000 x 7,000 = 77 s."""
    clock, stream = FakeClock(), FakeStream(tty=False)
    bar = ProgressLine(10_000, stream=stream, warmup_steps=400, clock=clock)
    assert bar.eta(1000, train_s=3.0) == pytest.approx(45.0)
    clock.now += 10.0
    assert bar.eta(2000, train_s=1.0) == pytest.approx(80.0)  # train_s only counts for the first epoch
    clock.now += 12.0
    assert bar.eta(3000) == pytest.approx(77.0)


def test_the_eta_as_printed_and_unknown_while_only_warm_up_ran():
    clock, stream = FakeClock(), FakeStream(tty=False)
    bar = ProgressLine(100_000, stream=stream, warmup_steps=5000, clock=clock)
    bar.update(1000, 1000.0, None, train_s=1.0)  # all warm-up: no learning step to time
    clock.now += 3600.0 + 61.0
    bar.update(2000, 1000.0, None)  # 3,661 s per 1,000 steps x 98,000 left = 358,778 s
    first, second = stream.getvalue().splitlines()
    assert eta_of(first) == "?"
    assert eta_of(second) == "99:39:38"


def test_a_resumed_runs_eta_counts_only_this_processs_steps():
    """Resumed at 6,000 of 10,000 steps (no warm-up left): its first epoch, 2 s for 1,000 steps,
    gives 2 s / 1,000 x 3,000 left = 6 s."""
    clock = FakeClock()
    bar = ProgressLine(10_000, stream=FakeStream(tty=False), first_steps=6000, warmup_steps=400, clock=clock)
    assert bar.eta(7000, train_s=2.0) == pytest.approx(6.0)
    clock.now += 4.0
    assert bar.eta(8000) == pytest.approx(8.0)
    assert math.isnan(ProgressLine(10, stream=FakeStream(tty=False)).eta(5))  # no train_s: unknown


# ---------------------------------------------------------------------------------------------------
# The end-of-run summary, from rows built by hand.

from pathlib import Path  # noqa: E402

from apaa_jax.config import build_config  # noqa: E402
from apaa_jax.runs.logger import CPU_BUDGET_STEPS, cpu_budget_note, run_summary  # noqa: E402
from apaa_jax.runs.loop import TrainResult  # noqa: E402


def hand_rows(returns, rates, wall_per_epoch=10.0, steps_per_epoch=1000, first_epoch=0, scale=1.0):
    return [dict(epoch=e, env_steps=(e + 1) * steps_per_epoch, wall_s=(e + 1) * wall_per_epoch,
                 eval_return_mean=ret, env_steps_per_s=rate, per_seed={"policy_scale": [scale, scale]})
            for e, ret, rate in zip(range(first_epoch, first_epoch + len(returns)), returns, rates)]


def hand_result(rows, run_dir="runs/x", finished=True, diverged=False):
    return TrainResult(state=None, rows=rows, run_dir=Path(run_dir) if run_dir else None, trainer=None,
                       finished=finished, diverged=diverged)


def test_the_summary_of_a_finished_pendulum_run():
    """Epochs of 1,000 steps trained at 500, 1,000 and 1,000 steps/s per seed: 3,000 steps in
    2 + 1 + 1 = 4 s, 750 steps/s per seed, 1,500 over the 2 seeds."""
    cfg = build_config({"env": "pendulum", "total_steps": 3000, "eval_every": 1000, "num_seeds": 2})
    rows = hand_rows([-1200.0, -300.25, -450.0], [500.0, 1000.0, 1000.0], wall_per_epoch=1261.0 / 3)
    text = run_summary(hand_result(rows), cfg)
    lines = text.splitlines()
    assert lines[0] == "done: 3,000 env steps per seed (2 seeds) in 0:21:01"
    assert lines[1] == "  eval return: best -300.2 at 2,000 env steps, final -450.0 (mean over 2 seeds)"
    assert lines[2].startswith("  speed: 750 env steps/s per seed, 1,500 over all 2 seeds (training time")
    assert lines[3] == "  run directory: runs/x"
    assert "pendulum has no renderer" in lines[4] and "env=hopper" in lines[4]
    assert "apaa_jax.render run_dir=" not in text and "resume=" not in text and "diverged" not in text
    assert len(lines) == 5


def test_the_summary_of_an_mjx_run_gives_the_render_command():
    cfg = build_config({"env": "hopper", "total_steps": 2000, "eval_every": 1000, "num_envs": 1})
    text = run_summary(hand_result(hand_rows([None, 12.0], [100.0, 100.0]), run_dir="runs/hop"), cfg)
    assert "  eval return: best 12.0 at 2,000 env steps, final 12.0\n" in text + "\n"  # a NaN (null) row skipped
    assert "  speed: 100 env steps/s per seed (training time" in text
    assert text.splitlines()[-1] == "  watch the policy: python -m apaa_jax.render run_dir=runs/hop out=policy.html"


def test_the_summary_of_a_run_stopped_by_the_time_limit_says_how_to_go_on():
    cfg = build_config({"env": "hopper", "total_steps": 5000, "eval_every": 1000, "num_envs": 1})
    text = run_summary(hand_result(hand_rows([1.0, 2.0], [10.0, 10.0]), run_dir="runs/h", finished=False), cfg)
    assert text.splitlines()[0] == "stopped by the time limit at 2,000 of 5,000 env steps per seed in 0:00:20"
    assert "  go on from its checkpoint: python -m apaa_jax.train resume=runs/h" in text.splitlines()


def test_the_summary_of_a_resumed_run_covers_all_its_rows():
    """Rows 0-1 read back from the checkpoint's metrics (the best among them), row 2 trained now."""
    cfg = build_config({"env": "pendulum", "total_steps": 3000, "eval_every": 1000, "resume": "runs/p"})
    rows = hand_rows([-900.0, -200.0, -250.0], [1000.0, 1000.0, 250.0])
    text = run_summary(hand_result(rows, run_dir="runs/p"), cfg)
    assert text.splitlines()[0] == "done: 3,000 env steps per seed in 0:00:30 (counting the launches it resumed)"
    assert "best -200.0 at 2,000 env steps, final -250.0" in text
    assert "  speed: 500 env steps/s per seed" in text  # 3,000 steps in 1 + 1 + 4 s


def test_the_summary_says_when_the_policy_scale_diverged():
    cfg = build_config({"env": "pendulum", "total_steps": 1000, "eval_every": 1000})
    text = run_summary(hand_result(hand_rows([-1.0], [1.0]), run_dir=None, diverged=True), cfg)
    assert "policy scale σ diverged" in text
    assert "run directory" not in text and "render" not in text  # nothing written: write=False
    assert len(text.splitlines()) == 4


def test_a_resumed_runs_diverged_flag_comes_from_the_rows_read_back():
    from apaa_jax.runs.health import DIVERGING_SCALE, rows_diverged

    assert not rows_diverged(hand_rows([1.0, 2.0], [1.0, 1.0]))
    assert rows_diverged(hand_rows([1.0], [1.0], scale=DIVERGING_SCALE * 2))
    assert not rows_diverged([dict(epoch=0, env_steps=1, per_seed={"policy_scale": [None]}), dict(epoch=1, env_steps=2)])


# ---------------------------------------------------------------------------------------------------
# The note that a GPU-sized budget runs on a CPU.

def test_a_gpu_sized_budget_on_a_cpu_gets_a_note():
    big = build_config({"env": "humanoid", "total_steps": 3_145_728, "num_envs": 128, "eval_every": 131_072})
    note = cpu_budget_note(big, backend="cpu")
    assert note.startswith("note: this budget (3,145,728 env steps per seed) is sized for a GPU; on this CPU")
    assert "python -m apaa_jax.train (pendulum" in note and "total_steps=" in note and "\n" not in note
    assert cpu_budget_note(big, backend="gpu") is None
    assert cpu_budget_note(big, backend="cuda") is None
    small = build_config({"env": "pendulum", "total_steps": 20_000})
    assert cpu_budget_note(small, backend="cpu") is None
    # Over the seeds: 10 seeds x 60,000 steps pass the 500,000 in all.
    seeds = build_config({"env": "pendulum", "total_steps": 60_000, "eval_every": 1000, "num_seeds": 10})
    assert CPU_BUDGET_STEPS == 500_000 and "60,000 env steps per seed x 10 seeds" in cpu_budget_note(seeds,
                                                                                                      backend="cpu")
    # A resumed run counts what it has left: 2 of 60 epochs, 20,000 steps in all.
    assert cpu_budget_note(seeds, backend="cpu", first_epoch=58) is None
    assert "still to run" in cpu_budget_note(seeds, backend="cpu", first_epoch=1)


# ---------------------------------------------------------------------------------------------------
# A tiny run through the command line: the note, the compile line, the progress lines, the summary.

def test_a_tiny_run_prints_the_compile_line_progress_and_summary(tmp_path, capsys, monkeypatch):
    import jax

    from apaa_jax.runs import logger
    from apaa_jax.train import main
    from conftest import TINY

    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    monkeypatch.setattr(logger, "CPU_BUDGET_STEPS", 100)  # the 200 steps below count as a big budget
    run_dir = tmp_path / "run"
    args = [f"{k}={v}" for k, v in TINY.items()] + ["total_steps=200", "warmup_steps=100", "eval_every=100",
                                                     f"run_dir={run_dir}"]
    assert main(args) == 0
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    notes = [i for i, line in enumerate(err) if line.startswith("note: this budget (200 env steps per seed)")]
    compiling = [i for i, line in enumerate(err) if line == logger.COMPILING]
    bars = [line for line in err if line.startswith("[")]
    assert len(notes) == 1 and len(compiling) == 1 and notes[0] < compiling[0], err
    assert [line.split()[2] for line in bars] == ["100/200", "200/200"], err  # not a tty: one line per epoch
    assert "ETA ?" in bars[0]  # the first epoch was all warm-up
    out = captured.out.splitlines()
    assert out[0].startswith("done: 200 env steps per seed in ") and out[1].startswith("  eval return: best ")
    assert f"  run directory: {run_dir}" in out and "pendulum has no renderer" in out[-1]


def test_no_compile_line_without_progress(tmp_path, capsys):
    from apaa_jax.runs import logger, loop
    from conftest import TINY

    cfg = build_config({**TINY, "total_steps": 100, "warmup_steps": 50, "eval_every": 100})
    result = loop.train(cfg, write=False, progress=False)
    assert result.finished and not result.diverged and len(result.rows) == 1
    assert logger.COMPILING not in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------
# overwrite=true leaves nothing of the old run.

def test_overwrite_clears_the_old_runs_tensorboard_events(tmp_path):
    from apaa_jax.runs.rundir import prepare

    run_dir = tmp_path / "run"
    (run_dir / "tensorboard").mkdir(parents=True)
    (run_dir / "tensorboard" / "events.out.tfevents.1.old").write_bytes(b"old curves")
    (run_dir / "metrics.jsonl").write_text("{}\n")
    (run_dir / "notes.txt").write_text("the user's own file")
    cfg = build_config({"env": "pendulum", "run_dir": str(run_dir), "overwrite": True})
    assert prepare(cfg) == run_dir
    assert sorted(p.name for p in run_dir.iterdir()) == ["config.yaml", "notes.txt"]


# ---------------------------------------------------------------------------------------------------
# Quiet imports.

def test_brax_and_mjx_print_neither_the_warp_lines_nor_the_maintenance_warning():
    """In a fresh process: importing apaa_jax, then brax and MJX, and building an MJX task (where
    Brax warns) prints neither; the filter is on that warning's text, not on every UserWarning
    (another one still shows)."""
    code = ("import warnings, apaa_jax\n"
            "from apaa_jax.envs import make_env\n"
            "import brax.envs, mujoco.mjx\n"
            "make_env('hopper')\n"
            "warnings.warn('another warning', UserWarning)\n"
            "print('finished')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    both = proc.stdout + proc.stderr
    assert "Failed to import" not in both and "not actively being" not in both, both
    assert proc.stdout.strip().splitlines()[-1] == "finished"
    assert "another warning" in proc.stderr


def test_the_quiet_import_keeps_every_other_line(capsys):
    import re

    from apaa_jax import _QuietLoader

    class Printing:
        def create_module(self, spec):
            return None

        def exec_module(self, module):
            print("Failed to import warp: No module named 'warp'")
            print("Failed to import warp: CUDA driver too old")
            print("Failed to import mujoco_warp: No module named 'warp'")
            print("something else")

    _QuietLoader(Printing(), re.compile(r"Failed to import (warp|mujoco_warp): No module named 'warp'")
                 ).exec_module(None)
    assert capsys.readouterr().out == "Failed to import warp: CUDA driver too old\nsomething else\n"


def test_a_message_mid_run_starts_on_a_line_of_its_own():
    stream = FakeStream(tty=True)
    bar = ProgressLine(3000, stream=stream, clock=FakeClock())
    bar.update(1000, 1.0, None)
    bar.close()  # what the loop does before printing its divergence warning
    stream.write("warning: ...\n")
    bar.update(2000, 1.0, None)
    bar.close()
    bar.close()  # a second close adds nothing
    text = stream.getvalue()
    assert "\nwarning: ...\n\r" in text and text.endswith("\n") and text.count("\n") == 3
