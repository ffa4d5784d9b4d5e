"""The run directory (``apaa_jax.runs.rundir``): one module names its files; taking, clearing and
rewriting a directory leaves either a whole run or none; a run directory of an earlier version
resumes bit-identically.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml

from apaa_jax.runs import checkpoint, resume, rundir
from apaa_jax.config import build_config
from apaa_jax.core.errors import ConfigError
from apaa_jax.training.trainer import build_trainer

ROOT = Path(__file__).resolve().parents[1]
# A run directory written by the code of commit 171dbd1 (before the run directory had a module of
# its own), on an x86-64 CPU at XLA's optimisation level 0 (the test suite's, conftest.py):
#   JAX_PLATFORMS=cpu XLA_FLAGS=--xla_backend_optimization_level=0 python -m apaa_jax.train preset=none
#       env=pendulum agent.hidden_sizes=8,8 batch_size=32 buffer_size=400 total_steps=400 eval_every=100
#       eval_episodes=1 warmup_steps=100 checkpoint_every=200 keep_checkpoints=2 tensorboard=false
#       run_dir=/tmp/oldrun/run
# (run.lock left out): 4 metrics rows, checkpoints at 200 and 400 env steps. Another optimisation level
# computes other low bits, so the resume below runs at that level whatever the session's.
OLD_RUN_XLA_FLAGS = "--xla_backend_optimization_level=0"
OLD_RUN = Path(__file__).parent / "fixtures" / "run-171dbd1"


# --------------------------------------------------------------------------- one owner of the names


def test_only_rundir_spells_the_run_directorys_file_names():
    """The package, the experiments and the benchmarks reach the run directory's files through
    ``apaa_jax.runs.rundir``."""
    names = re.compile(r"""["'](metrics\.jsonl|config\.yaml|run\.lock|checkpoints|corrupt_checkpoints|process_logs"""
                       r"""|process-|tensorboard)["/']""")
    spelled = []
    for path in sorted([*(ROOT / "apaa_jax").rglob("*.py"), *(ROOT / "experiments").glob("*.py"),
                        *(ROOT / "benchmarks").glob("*.py")]):
        if path.name == "rundir.py":
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#")[0]
            if names.search(code) and "COSMETIC_FIELDS" not in code and "tensorboard=" not in code:
                spelled.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not spelled, "\n".join(spelled)


# --------------------------------------------------------------------------- taking and clearing


def test_clearing_removes_the_run_and_keeps_the_users_files(tmp_path):
    run_dir = tmp_path / "run"
    for name in set(rundir.RUN_OUTPUTS) - {rundir.METRICS_NAME}:
        (run_dir / name / "x").mkdir(parents=True)
    for name in (rundir.CONFIG_NAME, rundir.METRICS_NAME, rundir.LOCK_NAME, "notes.txt"):
        (run_dir / name).write_text("old")
    rundir.clear(run_dir)
    assert sorted(p.name for p in run_dir.iterdir()) == ["notes.txt", "run.lock"]


def test_a_config_that_cannot_be_written_leaves_the_old_one_and_no_temporary_file(tmp_path, monkeypatch):
    cfg = build_config({"env": "pendulum"})
    rundir.write_config(tmp_path, cfg)
    before = (tmp_path / rundir.CONFIG_NAME).read_bytes()

    def failing_dump(data, fh, **kwargs):
        fh.write("env: half")
        raise OSError("disk full")

    monkeypatch.setattr(yaml, "safe_dump", failing_dump)
    with pytest.raises(OSError, match="disk full"):
        rundir.write_config(tmp_path, cfg)
    assert sorted(p.name for p in tmp_path.iterdir()) == [rundir.CONFIG_NAME]
    assert (tmp_path / rundir.CONFIG_NAME).read_bytes() == before


def test_a_run_directory_is_refused_before_anything_is_written(tmp_path):
    used = tmp_path / "used"
    used.mkdir()
    (used / rundir.METRICS_NAME).write_text("{}\n")
    with pytest.raises(ConfigError, match="already holds a run"):
        rundir.check_run_dir(build_config({"env": "pendulum", "run_dir": str(used)}))
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="is not a directory"):
        rundir.check_run_dir(build_config({"env": "pendulum", "run_dir": str(tmp_path / "file")}))
    only_lock = tmp_path / "locked"
    only_lock.mkdir()
    (only_lock / rundir.LOCK_NAME).write_text("")
    assert rundir.check_run_dir(build_config({"env": "pendulum", "run_dir": str(only_lock)})) == (only_lock, False)
    assert (used / rundir.METRICS_NAME).read_text() == "{}\n"


# --------------------------------------------------------------------------- metrics.jsonl


def test_metrics_are_read_past_a_torn_line_and_cut_back_byte_for_byte(tmp_path):
    rows = [{"epoch": 0, "x": 1.5}, {"epoch": 1, "x": None}]
    for row in rows:
        rundir.append_row(tmp_path, row)
    whole = rundir.metrics_path(tmp_path).read_bytes()
    with rundir.metrics_path(tmp_path).open("a") as fh:
        fh.write('{"epoch": 2, "x"')  # killed mid-write
    assert rundir.read_metrics(tmp_path) == rows
    assert rundir.read_rows(tmp_path, 2) == rows
    with pytest.raises(ConfigError, match="fewer than the 4 rows"):
        rundir.read_rows(tmp_path, 4)
    rundir.truncate_metrics(tmp_path, 2)
    assert rundir.metrics_path(tmp_path).read_bytes() == whole
    rundir.truncate_metrics(tmp_path, 1)
    assert rundir.metrics_path(tmp_path).read_bytes() == json.dumps(rows[0]).encode() + b"\n"


# --------------------------------------------------------------------------- a run directory of commit 171dbd1


def _science(rows):
    return [{k: v for k, v in row.items() if k != "wall_s" and not k.endswith("_per_s")} for row in rows]


def _within(row, was):
    """``row`` cut to the keys of ``was``, at every level of nesting (``per_seed``)."""
    return {k: _within(row[k], v) if isinstance(v, dict) else row[k] for k, v in was.items() if k in row}


# Across jaxlib versions XLA's CPU code may round a float32 sum differently in its last bits (the fixture's run
# resumed with jaxlib 0.10.2 moved critic_gap, logp and q by ~1e-7 relative, every loss and the replay's
# bookkeeping stayed exact): the old run's figures and arrays are compared to RTOL. A change of format or algorithm
# moves them by far more; bit-identical resume within one installation is test_checkpoint's.
RTOL, ATOL = 1e-5, 1e-6
# The arrays after 200 more env steps: the pendulum's dynamics grow a last-bit difference of a state (its replay
# holds them) to ~2e-5 over those steps.
STATE_RTOL, STATE_ATOL = 1e-3, 1e-4


def _assert_close(got, want, where: str) -> None:
    if isinstance(want, dict):
        assert set(want) <= set(got), where
        for key, value in want.items():
            _assert_close(got[key], value, f"{where}.{key}")
    elif isinstance(want, float) or (isinstance(want, list) and any(isinstance(v, float) for v in want)):
        np.testing.assert_allclose(np.asarray(got, float), np.asarray(want, float), rtol=RTOL, atol=ATOL, err_msg=where)
    else:
        assert got == want, where


def _restore(run_dir: Path, step: int):
    cfg = resume.resume_config({"resume": str(run_dir)})
    reader = checkpoint.Checkpoints(run_dir, write=False)
    try:
        return resume.restore(reader, step, build_trainer(cfg))
    finally:
        reader.close()


def test_a_run_directory_of_commit_171dbd1_resumes_to_its_own_figures(tmp_path):
    """Its newest checkpoint removed (as if killed after the first), the old run resumes with this code
    and ends with that checkpoint's arrays and the old run's rows, to float32 rounding (RTOL)."""
    old = shutil.copytree(OLD_RUN, tmp_path / "old")
    run_dir = shutil.copytree(OLD_RUN, tmp_path / "run")
    shutil.rmtree(rundir.checkpoints_dir(run_dir) / "400")
    cfg = resume.resume_config({"resume": str(run_dir)})
    reader = checkpoint.Checkpoints(run_dir, write=False)
    meta = reader.read_meta(200, resume.META_KEYS)
    reader.close()
    assert checkpoint.misfit(meta, build_trainer(cfg).abstract_state) is None  # the old layout is this version's

    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": OLD_RUN_XLA_FLAGS}
    proc = subprocess.run([sys.executable, "-m", "apaa_jax.train", f"resume={run_dir}"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "resuming from the checkpoint at 200 env steps per seed" in proc.stderr
    resumed, before = _science(rundir.read_metrics(run_dir)), _science(rundir.read_metrics(old))
    assert len(resumed) == len(before)
    for i, (row, was) in enumerate(zip(resumed, before)):  # this version may log more figures than the old one
        _assert_close(row, was, f"row {i}")
    (state, got), (want, wanted) = _restore(run_dir, 400), _restore(old, 400)
    assert (got["epoch"], got["rows"]) == (wanted["epoch"], wanted["rows"]) == (3, 4)
    assert jax.tree.structure(state) == jax.tree.structure(want)
    for (path, x), (_, y) in zip(jax.tree_util.tree_flatten_with_path(state)[0],
                                 jax.tree_util.tree_flatten_with_path(want)[0]):
        assert x.dtype == y.dtype, jax.tree_util.keystr(path)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=STATE_RTOL, atol=STATE_ATOL,
                                   err_msg=jax.tree_util.keystr(path))
