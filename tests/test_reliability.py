"""Faults a run must survive (docs/reliability.md): SIGTERM/SIGINT, a second writer, a full or
read-only disk, a torn metrics line, SIGKILL anywhere, and messages a user can read.

The runs are test_checkpoint's small pendulum config through the CLI in subprocesses sharing a
persistent XLA cache; every resumed run must end bit-identical to one uninterrupted run.
``pytest -m slow tests/test_reliability.py`` runs the ten-kill version too (the default suite
deselects ``slow``).
"""

from __future__ import annotations

import errno
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from apaa_jax import checkpoint, resume, runlock
from apaa_jax.config import ConfigError
from apaa_jax.train import main as train_main
from test_checkpoint import (ARGS, FINAL, assert_same_arrays, assert_same_final_state, cli, copy_run, env,  # noqa: F401
                             reference, restore, rows, snapshot, steps)


def start(env, *args, stderr=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "apaa_jax.train", *args], env=env, stdout=subprocess.DEVNULL,
                            stderr=stderr, text=True)


def wait_for(condition, proc: subprocess.Popen, timeout: float = 300, poll: float = 0.005) -> bool:
    """Poll ``condition`` until it holds (True) or ``proc`` ends (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    raise TimeoutError("the run neither reached the moment nor ended")


def metric_rows(run_dir: Path) -> int:
    path = run_dir / "metrics.jsonl"
    return path.read_bytes().count(b"\n") if path.is_file() else 0


def assert_finishes_like_the_reference(env, run_dir: Path, reference: Path) -> subprocess.CompletedProcess:
    resumed = cli(env, f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr
    assert rows(run_dir) == rows(reference)
    assert_same_final_state(run_dir, reference)
    return resumed


# --------------------------------------------------------------------------- (1) SIGTERM and SIGINT


def test_sigterm_stops_at_an_epoch_boundary_with_exit_75_and_resumes_bit_identically(env, reference, tmp_path):
    run_dir = tmp_path / "run"
    proc = start(env, *ARGS, f"run_dir={run_dir}")
    assert wait_for(lambda: metric_rows(run_dir) >= 1, proc), proc.communicate()[1]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 75, err
    last = err.strip().splitlines()[-1]
    assert "stopped by SIGTERM after a checkpoint" in last and f"python -m apaa_jax.train resume={run_dir}" in last
    saved = steps(run_dir)
    assert saved and str(FINAL) not in saved
    assert len(rows(run_dir)) == int(saved[-1]) // 200  # the checkpoint has seen every row written

    resumed = assert_finishes_like_the_reference(env, run_dir, reference)
    assert f"resuming from the checkpoint at {int(saved[-1]):,} env steps per seed: " \
           f"{run_dir / 'checkpoints' / saved[-1]}" in resumed.stderr


def test_a_second_signal_exits_at_once_and_resume_then_says_to_start_again(env, tmp_path):
    """Both signals while the first epoch runs: no checkpoint yet, so resume= says to start again."""
    run_dir = tmp_path / "run"
    proc = start(env, *ARGS, f"run_dir={run_dir}")
    assert wait_for(lambda: (run_dir / "config.yaml").is_file(), proc), proc.communicate()[1]
    proc.send_signal(signal.SIGINT)
    time.sleep(0.3)  # two pending signals of one kind are one: let the first be taken
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 75, err
    assert "SIGINT again: stopping now" in err and "Traceback" not in err
    assert not checkpoint.has_checkpoint(run_dir)
    resumed = cli(env, f"resume={run_dir}")
    assert resumed.returncode == 2
    line = resumed.stderr.strip()
    assert len(line.splitlines()) == 1 and "before its first checkpoint" in line and "overwrite=true" in line


# --------------------------------------------------------------------------- (2) one writer per run directory


def test_a_second_writer_is_refused_naming_the_holder_and_a_dead_holders_lock_does_not_block(env, tmp_path, capsys):
    run_dir = tmp_path / "run"
    holder = start(env, *ARGS, "total_steps=1000000", f"run_dir={run_dir}", stderr=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: checkpoint.has_checkpoint(run_dir), holder, poll=0.1)
        before = (run_dir / "config.yaml").read_bytes()
        second = cli(env, f"resume={run_dir}", "total_steps=1000000")  # a second process
        assert second.returncode == 2, second.stderr
        line = second.stderr.strip().splitlines()[-1]
        assert line.startswith("error: resume: ") and f"is in use by process {holder.pid}" in line, line
        capsys.readouterr()
        assert train_main([*ARGS, f"run_dir={run_dir}", "overwrite=true"]) == 2  # and this one
        assert f"error: run_dir: {run_dir} is in use by process {holder.pid}" in capsys.readouterr().err
        assert holder.poll() is None and (run_dir / "config.yaml").read_bytes() == before
    finally:
        holder.kill()
        holder.wait()
    assert (run_dir / runlock.LOCK_NAME).read_text().strip() == str(holder.pid)  # left behind ...
    runlock.check_unlocked(run_dir)  # ... and blocking nothing
    lock = runlock.RunLock(run_dir)
    try:
        with pytest.raises(ConfigError, match=f"in use by process {os.getpid()}"):
            runlock.RunLock(run_dir)  # flock: another open of the file conflicts, in any process
    finally:
        lock.release()


# --------------------------------------------------------------------------- (3) a full or read-only disk


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_a_failed_save_exits_74_naming_the_path_and_resume_continues(reference, tmp_path, capsys, monkeypatch,
                                                                      code):
    """The OSError injected into orbax's save (as TensorStore reports it: wrapped, its text in the message)."""
    import orbax.checkpoint as ocp

    run_dir = tmp_path / "run"
    real_save, calls = ocp.CheckpointManager.save, []

    def failing_save(self, step, *args, **kwargs):
        calls.append(step)
        if len(calls) == 2:
            raise ValueError(f"Error writing to {self.directory}/{step}: {os.strerror(code)}") from OSError(code, "")
        return real_save(self, step, *args, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "save", failing_save)
    capsys.readouterr()
    assert train_main([*ARGS, f"run_dir={run_dir}"]) == 74
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: saving checkpoint {run_dir.absolute() / 'checkpoints' / '800'} failed: "
                              f"{os.strerror(code)}"), err[-1]
    assert "400" in steps(run_dir) and "800" not in steps(run_dir)  # the previous one is there ...
    monkeypatch.setattr(ocp.CheckpointManager, "save", real_save)
    restore(run_dir, 400)  # ... and intact
    resumed = resume.resume_config({"resume": str(run_dir)})
    from apaa_jax.loop import train

    assert train(resumed, progress=False).finished
    assert rows(run_dir) == rows(reference)
    assert_same_final_state(run_dir, reference)


def test_a_really_full_disk_exits_74_and_resume_continues_once_space_is_back(reference, tmp_path, capsys):
    """A tmpfs with room for two checkpoints but not three (keep_checkpoints=3): the third save fails."""
    mount = tmp_path / "disk"
    mount.mkdir()
    size = 2 * sum(p.stat().st_size for p in (reference / "checkpoints" / "1200").rglob("*") if p.is_file()) + 150_000
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        run_dir = mount / "run"
        capsys.readouterr()
        assert train_main([*ARGS, f"run_dir={run_dir}"]) == 74
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: ") and "No space left on device (ENOSPC)" in err[-1], err[-1]
        assert str(run_dir) in err[-1] and "Traceback" not in "\n".join(err)
        newest = steps(run_dir)
        newest = max(int(s) for s in newest if s.isdigit())
        restore(run_dir, newest)  # intact
        subprocess.run(["mount", "-o", f"remount,size={50 * size}", str(mount)], check=True)
        assert train_main([f"resume={run_dir}"]) == 0
        assert rows(run_dir) == rows(reference)
        assert_same_final_state(run_dir, reference)
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


# --------------------------------------------------------------------------- (4) a torn metrics line


def test_a_torn_metrics_line_is_read_past_and_repaired_on_resume(reference, tmp_path):
    from apaa_jax import results

    run_dir = copy_run(reference, tmp_path / "run")
    want = (reference / "metrics.jsonl").read_bytes()
    (run_dir / "metrics.jsonl").write_bytes(want + want.split(b"\n")[0][:37])  # killed mid-write
    assert len(results.load_run(run_dir).env_steps) == 10
    assert train_main([f"resume={run_dir}"]) == 0  # at its end already: only the repair
    assert (run_dir / "metrics.jsonl").read_bytes() == want


# --------------------------------------------------------------------------- (5) SIGKILL anywhere


def kill_anywhere(env, reference, tmp_path, kills: int, seed: int) -> list[str]:
    """Kill a run ``kills`` times, by turns at a random moment after it starts writing and inside a save,
    resuming it each time (or starting it again where it died before its first checkpoint); every
    complete checkpoint a killed run leaves and the finished run must equal the uninterrupted run's."""
    rng = random.Random(seed)
    run_dir, moments = tmp_path / "run", []
    for i in range(kills):
        resuming = checkpoint.has_checkpoint(run_dir)
        args = [f"resume={run_dir}"] if resuming else [*ARGS, f"run_dir={run_dir}", "overwrite=true"]
        config = run_dir / "config.yaml"
        before = config.stat().st_mtime_ns if config.exists() else None
        proc = start(env, *args, stderr=subprocess.DEVNULL)
        began: list[float] = []  # when it (re)wrote config.yaml: the run directory is its own from then

        def writing() -> bool:
            if not began and config.exists() and config.stat().st_mtime_ns != before:
                began.append(time.monotonic())
            return bool(began)

        if i % 2:  # inside a save: once orbax's temporary directory exists
            condition = lambda: writing() and any(p.name.endswith("orbax-checkpoint-tmp")  # noqa: E731
                                                  for p in (run_dir / "checkpoints").glob("*"))
            moment = "inside a save"
        else:
            delay = rng.uniform(0.0, 2.5)
            condition = lambda: writing() and time.monotonic() >= began[0] + delay  # noqa: E731
            moment = f"{delay:.2f} s after it took the run directory"
        if not wait_for(condition, proc, poll=0.001):
            break  # it finished first
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
        moments.append(moment)
        for step in set(steps(run_dir)) & {"1200", "1600", "2000"}:
            assert_same_arrays(restore(run_dir, int(step))[0], restore(reference, int(step))[0])
    if checkpoint.has_checkpoint(run_dir):
        assert_finishes_like_the_reference(env, run_dir, reference)
    else:
        refused = cli(env, f"resume={run_dir}")
        assert refused.returncode == 2 and "overwrite=true" in refused.stderr, refused.stderr
        assert cli(env, *ARGS, f"run_dir={run_dir}", "overwrite=true").returncode == 0
        assert rows(run_dir) == rows(reference)
        assert_same_final_state(run_dir, reference)
    assert steps(run_dir) == ["1200", "1600", "2000"]
    return moments


def test_killed_at_random_moments_each_resume_is_bit_identical(env, reference, tmp_path):
    assert len(kill_anywhere(env, reference, tmp_path, kills=2, seed=0)) >= 1


@pytest.mark.slow
def test_killed_ten_times_each_resume_is_bit_identical(env, reference, tmp_path):
    assert len(kill_anywhere(env, reference, tmp_path, kills=10, seed=1)) >= 5


# --------------------------------------------------------------------------- (7) messages a user can read


def test_a_run_killed_before_its_first_checkpoint_says_to_start_again(reference, tmp_path, capsys):
    run_dir = copy_run(reference, tmp_path / "run")
    shutil.rmtree(run_dir / "checkpoints")
    (run_dir / "checkpoints").mkdir()
    before = snapshot(run_dir)
    assert train_main([f"resume={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "before its first checkpoint" in err and "overwrite=true" in err
    assert snapshot(run_dir) == before


def test_a_loaded_policy_names_the_observation_shape_it_expects(reference):
    import apaa_jax

    act = apaa_jax.load_policy(reference)
    for bad in (np.zeros(4, np.float32), np.zeros((2, 5), np.float32), np.zeros((1, 2, 3), np.float32)):
        with pytest.raises(ValueError, match=r"obs: expected one observation of shape \(3,\) or a batch of shape "
                                             r"\(N, 3\) for pendulum; got shape"):
            act(bad)
    assert np.shape(act(np.zeros(3, np.float32))) == (1,)
