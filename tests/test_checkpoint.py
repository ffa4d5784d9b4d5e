"""Checkpoints and exact resume: kill and resume, damaged checkpoints, refusals, saved policies.

Every run is the same small pendulum config (10 epochs of 200 steps, a checkpoint every
2 epochs, 3 kept). Training runs go through the CLI in subprocesses that share a
persistent XLA compilation cache, so only the first one pays the full compile (a resumed
run must hit it too: it runs the very same executable as the uninterrupted one).
A test that kills or signals a run synchronises on the run's test-hook events (``Child``,
``apaa_jax.runs.testhooks``): the run is held at the point named, so the kill lands exactly there.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
import yaml

from apaa_jax.runs import checkpoint, resume, testhooks
from apaa_jax.runs.checkpoint import Checkpoints
from apaa_jax.config import ConfigError, build_config
from apaa_jax.training.trainer import Trainer, build_trainer
from apaa_jax.train import main as train_main

ARGS = ["preset=none", "env=pendulum", "agent.hidden_sizes=32,32", "batch_size=64", "buffer_size=5000", "total_steps=2000",
        "eval_every=200", "eval_episodes=2", "warmup_steps=300", "checkpoint_every=400", "keep_checkpoints=3",
        "tensorboard=false"]
FINAL = 2000


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """Subprocess environment: CPU and a persistent compilation cache (conftest's session one if set)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(tmp_path_factory.mktemp("xla-cache")))
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    return env


def cli(env, *args, module="apaa_jax.train", timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def reference(env, tmp_path_factory) -> Path:
    """One uninterrupted run, shared by every test (none of them may change it)."""
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    proc = cli(env, *ARGS, f"run_dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    return run_dir


class Child:
    """A process under test whose test-hook events (``apaa_jax.runs.testhooks``) come through a pipe:
    ``wait_for(event)`` blocks until the process reaches ``event``, and ``hold``/``pause`` name the
    event at which it stays until killed / until a signal's stop request, so that a kill or a
    signal lands exactly there. A context manager: the process is killed on leaving it."""

    HANG_GUARD_S = 600  # only against a test that would otherwise wait forever

    def __init__(self, cmd: Sequence[str], env: dict[str, str], *, hold: str | None = None,
                 pause: str | None = None, new_session: bool = False):
        read, write = os.pipe()
        env = {**env, testhooks.EVENTS_VAR: f"/dev/fd/{write}"}
        env.update({var: event for var, event in ((testhooks.HOLD_VAR, hold), (testhooks.PAUSE_VAR, pause)) if event})
        self._stderr = tempfile.TemporaryFile("w+")
        self.proc = subprocess.Popen(list(cmd), env=env, stdout=subprocess.DEVNULL, stderr=self._stderr,
                                     pass_fds=(write,), start_new_session=new_session)
        os.close(write)  # the process (and what it starts) now holds the only write end: EOF when it ends
        self._read, self._pending, self.seen = read, b"", []

    def __enter__(self) -> "Child":
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        os.close(self._read)
        self._stderr.close()

    def wait_for(self, event: str) -> bool:
        """Block until the process reaches ``event`` (True) or ends first (False)."""
        while event not in self.seen:
            if not select.select([self._read], [], [], self.HANG_GUARD_S)[0]:
                raise TimeoutError(f"no event in {self.HANG_GUARD_S} s; seen: {self.seen}")
            chunk = os.read(self._read, 4096)
            if not chunk:
                return False
            *lines, self._pending = (self._pending + chunk).split(b"\n")
            self.seen += [line.decode() for line in lines]
        return True

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def finish(self) -> tuple[int, str]:
        """The exit code and the stderr of the process, once it ends."""
        code = self.proc.wait(timeout=self.HANG_GUARD_S)
        self._stderr.seek(0)
        return code, self._stderr.read()


def train_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "apaa_jax.train", *args]


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def rows(run_dir: Path) -> list[dict]:
    """metrics.jsonl without the wall-clock and throughput fields."""
    with (run_dir / "metrics.jsonl").open() as fh:
        return [{k: v for k, v in json.loads(line).items() if k != "wall_s" and not k.endswith("_per_s")}
                for line in fh]


def restore(run_dir: Path, step: int = FINAL):
    cfg = build_config(ARGS)
    reader = Checkpoints(run_dir, write=False)
    try:
        return resume.restore(reader, step, build_trainer(cfg))
    finally:
        reader.close()


def assert_same_final_state(run_dir: Path, reference: Path) -> None:
    (state, meta), (want, want_meta) = restore(run_dir), restore(reference)
    assert (meta["epoch"], meta["rows"]) == (want_meta["epoch"], want_meta["rows"]) == (9, 10)
    assert_same_arrays(state, want)


def assert_same_arrays(state, want) -> None:
    """The same tree, and every leaf the same dtype and bits."""
    assert jax.tree.structure(state) == jax.tree.structure(want)
    for (path, x), (_, y) in zip(jax.tree_util.tree_flatten_with_path(state)[0],
                                 jax.tree_util.tree_flatten_with_path(want)[0]):
        assert x.dtype == y.dtype and np.array_equal(np.asarray(x), np.asarray(y)), jax.tree_util.keystr(path)


def snapshot(root: Path) -> dict[str, str]:
    """Every path under ``root`` with the sha256 of each file: compares a directory byte for byte."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


def steps(run_dir: Path) -> list[str]:
    return sorted(p.name for p in (run_dir / "checkpoints").iterdir())


# --------------------------------------------------------------------------- (1) kill and resume


@pytest.mark.parametrize("event, saved, logged", [("epoch 2 done", {"400"}, 3), ("saved 1200", {"400", "800", "1200"}, 6)],
                         ids=["with-a-row-past-checkpoint-400", "as-soon-as-checkpoint-1200-is-complete"])
def test_killed_run_resumes_bit_identically(env, reference, tmp_path, event, saved, logged):
    run_dir = tmp_path / "run"
    with Child(train_command(*ARGS, f"run_dir={run_dir}"), env, hold=event) as child:
        assert child.wait_for(event), child.finish()[1]
        child.signal(signal.SIGKILL)
        assert child.finish()[0] == -signal.SIGKILL
    assert set(steps(run_dir)) == saved and len(rows(run_dir)) == logged

    resumed = cli(env, f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr
    assert rows(run_dir) == rows(reference)
    assert_same_final_state(run_dir, reference)
    assert steps(run_dir) == steps(reference) == ["1200", "1600", "2000"]  # no half-written save left


def test_time_limited_run_chains_through_a_checkpoint(reference, tmp_path):
    """``time_limit_s`` stops after an epoch with a checkpoint; resuming finishes the very same run."""
    from apaa_jax.runs.loop import train

    run_dir = tmp_path / "run"
    first = train(build_config(ARGS), run_dir=run_dir, progress=False, time_limit_s=0.0)
    assert not first.finished and len(first.rows) == 1
    assert steps(run_dir) == ["200"]  # off the checkpoint period: saved because time ran out
    second = train(resume.resume_config({"resume": str(run_dir)}), progress=False)
    assert second.finished and len(second.rows) == 10
    assert rows(run_dir) == rows(reference)
    assert_same_final_state(run_dir, reference)


def test_time_limit_starts_no_epoch_that_would_end_past_it(monkeypatch):
    """The limit is judged by the last epoch's duration, so a next epoch that would overrun never starts.

    A fake clock for the loop alone ticks one second per reading; an epoch reads it four times
    (start, after training, the row's wall time, the limit check), so epoch e ends at 4e + 0 and
    lasts 3 s: with a limit of 10 s epoch 2 ends at 8 s, a third would end at 11 s > 10, so the
    run stops after two (stopping only after an epoch that ended past the limit would run three).
    """
    import itertools
    import types

    from apaa_jax.runs import loop

    ticks = itertools.count()
    monkeypatch.setattr(loop, "time", types.SimpleNamespace(perf_counter=lambda: float(next(ticks))))
    result = loop.train(build_config(ARGS), write=False, progress=False, time_limit_s=10.0)
    assert not result.finished and [row["env_steps"] for row in result.rows] == [200, 400]


# --------------------------------------------------------------------------- (2) damaged checkpoints


def truncate_files(directory: Path) -> None:
    for path in directory.rglob("*"):
        if path.is_file():
            path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def rewrite_with_a_flipped_bit(item: Path) -> None:
    """Damage that only the checksum sees: the item written again by orbax with one bit of its largest array
    flipped (as a bit flipped in memory or on the way to the disk would be), so that every file reads back.

    A bit flipped in the files themselves is no such damage: where it lands in the compressed data files
    varies from run to run (orbax writes the arrays concurrently), and it is caught either by the read or
    by the checksum or touches no array restored (``test_a_bit_flipped_in_a_file_never_goes_unseen``).
    """
    checkpointer = ocp.StandardCheckpointer()
    try:
        leaves, treedef = jax.tree.flatten(checkpointer.restore(item))
        leaves = [np.array(leaf) for leaf in leaves]
        largest = max(leaves, key=lambda leaf: leaf.nbytes)
        largest.reshape(-1).view(np.uint8)[largest.nbytes // 2] ^= 0x01
        rewritten = item.with_name(item.name + "-rewritten")
        checkpointer.save(rewritten, jax.tree.unflatten(treedef, leaves))
        checkpointer.wait_until_finished()
    finally:
        checkpointer.close()
    shutil.rmtree(item)
    rewritten.rename(item)


def test_interrupted_save_and_damaged_checkpoint_fall_back(env, reference, tmp_path):
    run_dir = copy_run(reference, tmp_path / "run")
    ckpts = run_dir / "checkpoints"
    (ckpts / "2000").rename(ckpts / "2000.orbax-checkpoint-tmp")  # a save cut off half-way ...
    truncate_files(ckpts / "2000.orbax-checkpoint-tmp")
    rewrite_with_a_flipped_bit(ckpts / "1600" / "state")  # ... and a complete checkpoint damaged afterwards

    resumed = cli(env, f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr
    assert "checkpoints/1600 is damaged: its arrays fail their checksum" in resumed.stderr
    assert "checkpoints/2000" not in resumed.stderr  # never considered
    assert rows(run_dir) == rows(reference)
    assert_same_final_state(run_dir, reference)
    assert steps(run_dir) == ["1200", "1600", "2000"]  # the temporary directory is gone
    assert [p.name.split("-")[0] for p in (run_dir / "corrupt_checkpoints").iterdir()] == ["1600"]


def test_truncated_newest_checkpoint_is_skipped_with_a_warning_of_at_most_three_lines(reference, tmp_path, capsys):
    run_dir = copy_run(reference, tmp_path / "run")
    truncate_files(run_dir / "checkpoints" / "2000")
    capsys.readouterr()
    _, meta = resume.restore_newest(run_dir, build_trainer(build_config(ARGS)), buffer=False)
    assert meta["env_steps"] == 1600
    err = capsys.readouterr().err.strip()  # not TensorStore's spec, which runs to ~1,100 lines
    assert "checkpoints/2000 is damaged" in err and len(err.splitlines()) <= 3, err[:2000]


def test_a_bit_flipped_in_a_file_never_goes_unseen(reference, tmp_path):
    """A bit flipped at each eighth of the state's largest data file, one at a time: each restore refuses the
    checkpoint or returns exactly the saved arrays, never other values."""
    want, _ = restore(reference, 1600)
    run_dir = copy_run(reference, tmp_path / "run")
    state_dir = run_dir / "checkpoints" / "1600" / "state"
    data = max((p for p in state_dir.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    saved = data.read_bytes()
    outcomes = []
    for eighth in range(1, 8):
        damaged = bytearray(saved)
        damaged[len(saved) * eighth // 8] ^= 0x01
        data.write_bytes(bytes(damaged))
        try:
            state, _ = restore(run_dir, 1600)
        except checkpoint.CorruptCheckpoint as err:
            outcomes.append(str(err).split(" (")[0])
            continue
        assert_same_arrays(state, want)
        outcomes.append("unchanged")
    data.write_bytes(saved)
    assert set(outcomes) <= {"its arrays fail their checksum", "its arrays are unreadable", "unchanged"}, outcomes
    assert set(outcomes) != {"unchanged"}, "no flipped bit reached an array: the test damaged nothing"


# --------------------------------------------------------------------------- (3) refusals


@pytest.fixture
def refused(reference, tmp_path, capsys):
    """Run the CLI in-process on a copy of the reference; check exit 2 and an untouched directory."""
    run_dir = copy_run(reference, tmp_path / "run")

    def run(*args, edit=None) -> str:
        if edit:
            edit(run_dir)
        before = snapshot(run_dir)
        capsys.readouterr()
        assert train_main([a.format(run_dir=run_dir) for a in args]) == 2
        assert snapshot(run_dir) == before
        return capsys.readouterr().err

    return run


def test_refuses_a_changed_computation(refused):
    err = refused("resume={run_dir}", "agent.alpha=0.2", "eval_every=400")
    assert "agent.alpha (saved 0.1, asked 0.2)" in err and "eval_every" in err


def test_refuses_an_existing_run_dir(refused):
    assert "already holds a run" in refused(*ARGS, "run_dir={run_dir}")


def test_refuses_a_checkpoint_of_another_shape(refused):
    def edit(run_dir):
        path = run_dir / "config.yaml"
        cfg = yaml.safe_load(path.read_text())
        cfg["agent"]["hidden_sizes"] = [64, 64]
        path.write_text(yaml.safe_dump(cfg, sort_keys=False))

    err = refused("resume={run_dir}", edit=edit)
    assert "holds env=pendulum algo=apaa" in err and "hidden_sizes=32,32" in err and "hidden_sizes=64,64" in err


def edit_meta(run_dir: Path, change) -> None:
    """Apply ``change`` to the meta item of every checkpoint in ``run_dir``."""
    metas = [p for p in (run_dir / "checkpoints").glob("*/meta/*") if '"layout"' in p.read_text()]
    assert metas, "no meta item found"
    for path in metas:
        meta = json.loads(path.read_text())
        change(meta)
        path.write_text(json.dumps(meta))


@pytest.mark.parametrize("field", ["layout", "structure"])
def test_refuses_the_state_layout_of_another_version_saying_so(refused, field):
    """Same config, but the state saved in another layout (as by a version with another AgentState):
    the message must not read as two identical descriptions, nor as a damaged checkpoint."""
    err = refused("resume={run_dir}", edit=lambda run_dir: edit_meta(run_dir, lambda m: m.update({field: "0" * 64})))
    assert "holds env=pendulum algo=apaa" in err and "as asked" in err
    assert f"state layout of another apaa_jax version ({field} hash 000000000000" in err
    assert "damaged" not in err


def test_structure_tells_an_empty_field_apart_where_the_leaves_read_the_same():
    """An empty field (None: no leaf) changes the tree orbax restores into, not the leaves' layout."""
    plain = dict(a=np.zeros(2), b=dict(c=np.ones(3)))
    with_empty = dict(plain, starts=None)
    assert checkpoint.layout(plain) == checkpoint.layout(with_empty)
    assert checkpoint.structure(plain) != checkpoint.structure(with_empty)
    assert checkpoint.structure(plain) == checkpoint.structure(jax.tree.map(np.asarray, plain))


def test_a_checkpoint_written_before_the_structure_hash_restores(reference, tmp_path):
    run_dir = copy_run(reference, tmp_path / "run")
    edit_meta(run_dir, lambda meta: meta.pop("structure"))
    state, meta = restore(run_dir)
    assert "structure" not in meta and meta["env_steps"] == FINAL
    want, _ = restore(reference)
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(want)))


def test_resume_checks_total_steps_and_reads_only(reference, tmp_path):
    """Raising total_steps may resume; going below the newest checkpoint may not; neither writes."""
    run_dir = copy_run(reference, tmp_path / "run")
    before = snapshot(run_dir)
    cfg = resume.resume_config({"resume": str(run_dir), "total_steps": "3000"})
    resumed = resume.resume(cfg, build_trainer(cfg))
    assert (resumed.step, len(resumed.rows), resumed.state.buffer is not None) == (FINAL, 10, True)
    low = dataclasses.replace(cfg, total_steps=1000)
    with pytest.raises(ConfigError, match="total_steps"):
        resume.resume(low, build_trainer(low))
    assert snapshot(run_dir) == before


def test_checkpoint_without_buffers_restores_empty_buffers(reference, tmp_path):
    cfg = build_config(ARGS + ["checkpoint_buffer=false"])
    trainer = build_trainer(cfg)
    state, _ = restore(reference)
    saver = Checkpoints(tmp_path, keep=1)
    resume.save(saver, trainer, state, epoch=9, rows=10)
    saver.close()
    assert not (tmp_path / "checkpoints" / str(FINAL) / "buffer").exists()
    restored, meta = resume.restore_newest(tmp_path, trainer)
    assert restored.buffer is None and meta["buffer"] is False
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(restored.agent), jax.tree.leaves(state.agent)))


# --------------------------------------------------------------------------- (4) the saved policy


def test_load_policy_and_evaluate(env, reference):
    import apaa_jax

    act = apaa_jax.load_policy(reference)
    one, batch = np.asarray(act(np.zeros(3, np.float32))), np.asarray(act(np.ones((5, 3), np.float32)))
    assert one.shape == (1,) and batch.shape == (5, 1)
    assert np.all(np.isfinite(batch)) and np.all(np.abs(batch) <= 1.0)
    with pytest.raises(ValueError, match="seed"):
        apaa_jax.load_policy(reference, seed=1)

    proc = cli(env, f"run_dir={reference}", "episodes=2", module="apaa_jax.evaluate")
    assert proc.returncode == 0, proc.stderr
    last = rows(reference)[-1]
    assert f"seed 0: return {last['eval_return'][0]:.3f}" in proc.stdout  # the run's last evaluation again


def test_evaluate_names_run_dir_when_it_cannot_load(reference, tmp_path, capsys):
    """The evaluate command's refusals name its own key, run_dir, not train's resume."""
    from apaa_jax.evaluate import main as evaluate_main

    assert evaluate_main([f"run_dir={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: run_dir:") and "holds no config.yaml" in err and len(err.splitlines()) == 1
    run_dir = copy_run(reference, tmp_path / "run")
    shutil.rmtree(run_dir / "checkpoints")
    (run_dir / "checkpoints").mkdir()
    assert evaluate_main([f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: run_dir:") and "no complete checkpoint" in err and "resume" not in err


def saved_and_restored(trainer: Trainer, state, directory: Path):
    """``state`` saved as epoch 0's checkpoint in ``directory`` and read back into a fresh trainer of its config."""
    saver = Checkpoints(directory, keep=1)
    try:
        step = resume.save(saver, trainer, state, epoch=0, rows=1)
    finally:
        saver.close()
    reader = Checkpoints(directory, write=False)
    try:
        restored, _ = resume.restore(reader, step, build_trainer(trainer.cfg))
    finally:
        reader.close()
    return restored


def test_a_start_pool_is_saved_and_a_resumed_epoch_equals_the_uninterrupted_one(tmp_path):
    """The pooled initial states travel in the env state: restored, the next epoch is the same."""
    cfg = build_config(ARGS + ["start_pool=3", "eval_every=100", "episode_length=40"])
    trainer = build_trainer(cfg)
    state, _ = trainer.run_epoch(trainer.init())
    restored = saved_and_restored(trainer, state, tmp_path)
    assert restored.env.starts is not None
    # without a pool the env state is the tree of checkpoints written before the pool existed
    plain = build_trainer(build_config(ARGS)).abstract_state.env
    assert not any("starts" in jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(plain)[0])
    np.testing.assert_array_equal(np.asarray(restored.env.starts.obs), np.asarray(state.env.starts.obs))
    want, _ = trainer.run_epoch(state)
    got, _ = trainer.run_epoch(restored)
    for (path, x), (_, y) in zip(jax.tree_util.tree_flatten_with_path(got)[0],
                                 jax.tree_util.tree_flatten_with_path(want)[0]):
        assert np.array_equal(np.asarray(x), np.asarray(y)), jax.tree_util.keystr(path)


@pytest.mark.parametrize("algo", ["td3", "apaa"])
def test_the_throughput_regimes_options_resume_to_the_uninterrupted_epoch(tmp_path, algo):
    """The throughput preset's learner state (observation statistics, LayerNorm critics, 3-step returns,
    several updates per step; TD3's own target actor) saved after an epoch and restored runs the next
    epoch exactly as the uninterrupted state does."""
    cfg = build_config(["preset=throughput", f"algo={algo}", "env=pendulum", "agent.hidden_sizes=16,16", "num_envs=8",
                        "batch_size=64", "updates_per_step=2", "buffer_size=4000", "warmup_steps=64",
                        "eval_every=160", "eval_episodes=2", "episode_length=40", "n_step=3", "tensorboard=false"])
    assert (cfg.n_step, cfg.agent.critic_layer_norm, cfg.agent.normalize_observations) == (3, True, True)
    assert_resumed_epoch_is_the_uninterrupted_one(cfg, tmp_path)


def assert_resumed_epoch_is_the_uninterrupted_one(cfg, directory: Path) -> None:
    """A run of ``cfg``'s state after one epoch, saved in ``directory`` and restored, runs the next epoch bit for
    bit as the uninterrupted state does."""
    trainer = build_trainer(cfg)
    state, _ = trainer.run_epoch(trainer.init())
    restored = saved_and_restored(trainer, state, directory)
    want, _ = trainer.run_epoch(state)
    got, _ = trainer.run_epoch(restored)
    assert_same_arrays(got, want)
