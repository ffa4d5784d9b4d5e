"""Faults a run must survive (docs/reliability.md): SIGTERM/SIGINT as GNU timeout, a batch system and
a terminal send them, a second writer, a full or read-only disk, a torn metrics line, SIGKILL
anywhere, bad input, and messages a user can read.

The runs are test_checkpoint's small pendulum config through the CLI in subprocesses sharing a
persistent XLA cache; every resumed run must end bit-identical to one uninterrupted run. A signal or
a kill lands where the run is held or paused by its test hooks (``Child``, ``apaa_jax.runs.testhooks``):
no test waits on a clock. ``pytest -m slow tests/test_reliability.py`` runs the ten-kill version too
(the default suite deselects ``slow``).
"""

from __future__ import annotations

import errno
import os
import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from apaa_jax.runs import checkpoint, resume, runlock
from apaa_jax.config import ConfigError
from apaa_jax.train import main as train_main
from test_checkpoint import (ARGS, FINAL, Child, assert_same_arrays, assert_same_final_state, cli,  # noqa: F401
                             copy_run, env, reference, restore, rows, snapshot, steps, train_command)

REPO = Path(__file__).resolve().parents[1]
STEPS_PER_EPOCH, SAVES = 200, (400, 800, 1200, 1600, 2000)  # ARGS: eval_every=200, checkpoint_every=400


def assert_finishes_like_the_reference(run_dir: Path, reference: Path, capsys) -> str:
    """Resume ``run_dir`` with the command line (in this process: no second start-up) to its end, equal
    to ``reference``; its stderr."""
    capsys.readouterr()
    code = train_main([f"resume={run_dir}"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert rows(run_dir) == rows(reference)
    assert_same_final_state(run_dir, reference)
    return err


def assert_stopped_once_with_a_checkpoint(err: str, run_dir: Path, step: int, signame: str = "SIGTERM") -> None:
    """One stop request, told once; its epoch's row written and checkpoint ``step`` saved; the resume
    command on the last line."""
    assert err.count("stopping after this epoch with a checkpoint") == 1 and "stopping now" not in err, err
    assert "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (
        f"stopped by {signame} after epoch {step // STEPS_PER_EPOCH} of {FINAL // STEPS_PER_EPOCH}: its metrics row "
        f"is written and a checkpoint saved at {step:,} env steps per seed; continue with: "
        f"python -m apaa_jax.train resume={run_dir}")
    assert max(int(s) for s in steps(run_dir)) == step and len(rows(run_dir)) == step // STEPS_PER_EPOCH


def signalled_twice(env, run_dir: Path, signum: int, between: str, **hook: str) -> tuple[int, str]:
    """The CLI on ARGS into ``run_dir``, held or paused at an event (``hold=`` or ``pause=``): sent ``signum``
    once it is there and again once it reaches the event ``between``; its exit code and stderr."""
    (event,) = hook.values()
    with Child(train_command(*ARGS, f"run_dir={run_dir}"), env, **hook) as child:
        assert child.wait_for(event), child.finish()[1]
        child.signal(signum)
        assert child.wait_for(between)
        child.signal(signum)
        return child.finish()


# --------------------------------------------------------------------------- (1) SIGTERM and SIGINT


@pytest.mark.parametrize("where, preserve_status, stopped_at", [
    ("epoch 0 done", False, 200),  # before the first periodic checkpoint (400): the stop saves one
    ("inside save 800", True, 1000),  # in a periodic save: it completes, the next epoch runs and saves
], ids=["before-the-first-periodic-checkpoint", "inside-a-periodic-save"])
def test_stopped_by_timeout_the_run_resumes_bit_identically(env, reference, tmp_path, capsys, where, preserve_status,
                                                            stopped_at):
    """GNU timeout signals the run and then its whole process group: one request, so one checkpoint.
    SIGALRM is what timeout's own timer sends it when the time is up: it then does just that."""
    run_dir = tmp_path / "run"
    cmd = ["timeout", *(["--preserve-status"] if preserve_status else []), "-s", "TERM", "600",
           *train_command(*ARGS, f"run_dir={run_dir}")]
    with Child(cmd, env, pause=where) as child:
        assert child.wait_for(where), child.finish()[1]
        child.signal(signal.SIGALRM)
        code, err = child.finish()
    assert code == (75 if preserve_status else 124), err  # 124: timeout's own code for "the time was up"
    assert_stopped_once_with_a_checkpoint(err, run_dir, stopped_at)
    assert_finishes_like_the_reference(run_dir, reference, capsys)


def test_the_slurm_script_under_a_kill_of_its_process_group_resumes_bit_identically(env, reference, tmp_path, capsys):
    """``kill -TERM -PGID`` of experiments/slurm_train.sh (as Slurm signals a job's processes): the run gets
    the group's SIGTERM and the script's, passed on a few milliseconds later; the script exits with the
    run's 75."""
    run_dir = tmp_path / "run"
    script = ["bash", str(REPO / "experiments" / "slurm_train.sh"), *ARGS, f"run_dir={run_dir}"]
    with Child(script, {**env, "PYTHON": sys.executable}, pause="epoch 1 done", new_session=True) as child:
        assert child.wait_for("epoch 1 done"), child.finish()[1]
        subprocess.run(["kill", "-TERM", "--", f"-{child.proc.pid}"], check=True)  # its own session: pgid = pid
        code, err = child.finish()
    assert code == 75, err
    assert_stopped_once_with_a_checkpoint(err, run_dir, 400)
    resumed = assert_finishes_like_the_reference(run_dir, reference, capsys)
    assert f"resuming from the checkpoint at 400 env steps per seed: {run_dir / 'checkpoints' / '400'}" in resumed


def test_two_signals_a_few_milliseconds_apart_are_one_request(env, reference, tmp_path, capsys):
    """The second SIGTERM sent as soon as the run has taken the first (a few ms later, after the first's
    message): told as the same request; the stop saves its checkpoint."""
    run_dir = tmp_path / "run"
    code, err = signalled_twice(env, run_dir, signal.SIGTERM, "stop requested by SIGTERM", pause="epoch 2 done")
    assert code == 75, err
    assert "SIGTERM again, " in err and " ms after the first: the same request" in err, err
    assert_stopped_once_with_a_checkpoint(err, run_dir, 600)
    assert_finishes_like_the_reference(run_dir, reference, capsys)


def test_a_later_signal_exits_at_once_and_resume_then_says_to_start_again(env, tmp_path, capsys):
    """Ctrl-C twice: the second SIGINT once the first one's window is over stops at once, here before the
    first checkpoint (the run held after its first epoch's row), so resume= says to start again."""
    run_dir = tmp_path / "run"
    code, err = signalled_twice(env, run_dir, signal.SIGINT, "signal window over", hold="epoch 0 done")
    assert code == 75, err
    assert "SIGINT: stopping after this epoch with a checkpoint; to stop at once instead, send it again 1 s or " \
           "more after this one" in err, err
    assert "SIGINT again, " in err and " s after the first: stopping now, without a new checkpoint" in err, err
    assert "Traceback" not in err and not checkpoint.has_checkpoint(run_dir) and len(rows(run_dir)) == 1
    capsys.readouterr()
    assert train_main([f"resume={run_dir}"]) == 2
    line = capsys.readouterr().err.strip()
    assert len(line.splitlines()) == 1 and "before its first checkpoint" in line and "overwrite=true" in line


def test_a_burst_is_signals_of_the_first_ones_kind_within_the_window():
    from apaa_jax.runs.signals import BURST_S, same_request

    first = (signal.SIGTERM, 100.0)
    assert BURST_S == 1.0
    assert same_request(first, signal.SIGTERM, 100.0) and same_request(first, signal.SIGTERM, 100.999)
    assert not same_request(first, signal.SIGTERM, 101.0)  # a second later: a request of its own
    assert not same_request(first, signal.SIGINT, 100.001)  # another kind: another sender


# --------------------------------------------------------------------------- (2) one writer per run directory


def test_a_second_writer_is_refused_naming_the_holder_and_a_dead_holders_lock_does_not_block(env, tmp_path, capsys):
    run_dir = tmp_path / "run"
    with Child(train_command(*ARGS, f"run_dir={run_dir}"), env, hold="saved 400") as holder:
        assert holder.wait_for("saved 400"), holder.finish()[1]
        before = (run_dir / "config.yaml").read_bytes()
        second = cli(env, f"resume={run_dir}", "total_steps=1000000")  # a second process
        assert second.returncode == 2, second.stderr
        line = second.stderr.strip().splitlines()[-1]
        assert line.startswith("error: resume: ") and f"is in use by process {holder.proc.pid}" in line, line
        capsys.readouterr()
        assert train_main([*ARGS, f"run_dir={run_dir}", "overwrite=true"]) == 2  # and this one
        assert f"error: run_dir: {run_dir} is in use by process {holder.proc.pid}" in capsys.readouterr().err
        assert holder.proc.poll() is None and (run_dir / "config.yaml").read_bytes() == before
    pid = holder.proc.pid  # killed on leaving the block
    assert (run_dir / runlock.LOCK_NAME).read_text().strip() == str(pid)  # left behind ...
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
    from apaa_jax.runs.loop import train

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
    from apaa_jax.analysis import results

    run_dir = copy_run(reference, tmp_path / "run")
    want = (reference / "metrics.jsonl").read_bytes()
    (run_dir / "metrics.jsonl").write_bytes(want + want.split(b"\n")[0][:37])  # killed mid-write
    assert len(results.read_run_curves(run_dir).env_steps) == 10
    assert train_main([f"resume={run_dir}"]) == 0  # at its end already: only the repair
    assert (run_dir / "metrics.jsonl").read_bytes() == want


# --------------------------------------------------------------------------- (5) SIGKILL anywhere


def next_points(run_dir: Path) -> tuple[list[str], list[str]]:
    """The events a run started on ``run_dir`` now reaches: its epochs' ends and the insides of its saves."""
    saved = [int(s) for s in steps(run_dir) if s.isdigit()] if checkpoint.has_checkpoint(run_dir) else [0]
    first_epoch = max(saved) // STEPS_PER_EPOCH
    return ([f"epoch {e} done" for e in range(first_epoch, FINAL // STEPS_PER_EPOCH)],
            [f"inside save {s}" for s in SAVES if s > max(saved)])


def kill_anywhere(env, reference, tmp_path, capsys, kills: int, seed: int) -> list[str]:
    """Kill a run ``kills`` times, by turns at the end of a random one of its epochs (its row written, its
    checkpoint not yet) and inside a random one of its saves (held there, so the kill lands inside it every
    time), resuming it each time (or starting it again where it died before its first checkpoint); every
    complete checkpoint a killed run leaves and the finished run must equal the uninterrupted run's."""
    rng = random.Random(seed)
    run_dir, moments = tmp_path / "run", []
    for i in range(kills):
        resuming = checkpoint.has_checkpoint(run_dir)
        args = [f"resume={run_dir}"] if resuming else [*ARGS, f"run_dir={run_dir}", "overwrite=true"]
        epoch_ends, saves = next_points(run_dir)
        moment = rng.choice(saves if i % 2 else epoch_ends)
        with Child(train_command(*args), env, hold=moment) as child:
            assert child.wait_for(moment), child.finish()[1]
            child.signal(signal.SIGKILL)
            assert child.finish()[0] == -signal.SIGKILL
        moments.append(moment)
        if moment.startswith("inside save"):
            assert (run_dir / "checkpoints" / f"{moment.split()[-1]}.orbax-checkpoint-tmp").is_dir()
        for step in set(steps(run_dir)) & {"1200", "1600", "2000"}:
            assert_same_arrays(restore(run_dir, int(step))[0], restore(reference, int(step))[0])
    if checkpoint.has_checkpoint(run_dir):
        assert_finishes_like_the_reference(run_dir, reference, capsys)
    else:
        capsys.readouterr()
        assert train_main([f"resume={run_dir}"]) == 2 and "overwrite=true" in capsys.readouterr().err
        assert train_main([*ARGS, f"run_dir={run_dir}", "overwrite=true"]) == 0
        assert rows(run_dir) == rows(reference)
        assert_same_final_state(run_dir, reference)
    assert steps(run_dir) == ["1200", "1600", "2000"]
    return moments


def test_killed_at_random_points_and_inside_a_save_each_resume_is_bit_identical(env, reference, tmp_path, capsys):
    assert len(kill_anywhere(env, reference, tmp_path, capsys, kills=2, seed=0)) == 2


@pytest.mark.slow
def test_killed_ten_times_each_resume_is_bit_identical(env, reference, tmp_path, capsys):
    assert len(kill_anywhere(env, reference, tmp_path, capsys, kills=10, seed=1)) == 10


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


@pytest.mark.parametrize("args, line", [
    (["seed=1", "seed=2"], "error: seed: given twice (seed=1 and seed=2); give each key once"),
    (["agent.alpha=0.2", "env=pendulum", "agent.alpha = 0.3"],
     "error: agent.alpha: given twice (agent.alpha=0.2 and agent.alpha=0.3); give each key once"),
])
def test_a_key_given_twice_is_refused_naming_it_and_nothing_is_written(tmp_path, capsys, args, line):
    capsys.readouterr()
    assert train_main([*args, f"run_dir={tmp_path / 'run'}"]) == 2
    assert capsys.readouterr().err.strip() == line
    assert not any(tmp_path.iterdir())


def test_a_loaded_policy_names_the_observation_shape_it_expects(reference):
    import apaa_jax

    act = apaa_jax.load_policy(reference)
    for bad in (np.zeros(4, np.float32), np.zeros((2, 5), np.float32), np.zeros((1, 2, 3), np.float32)):
        with pytest.raises(ValueError, match=r"obs: expected one observation of shape \(3,\) or a batch of shape "
                                             r"\(N, 3\) for pendulum; got shape"):
            act(bad)
    assert np.shape(act(np.zeros(3, np.float32))) == (1,)
