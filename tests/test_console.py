"""What a user sees while a run goes: the compile line, the progress line and its ETA, the
end-of-run summary, the CPU-budget note, a clean overwrite and quiet imports."""

import io
import math
import subprocess
import sys

import pytest

from apaa_jax.logger import ProgressLine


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
