"""A disk that refuses a write, for each file a run writes (config, metrics rows, checkpoints), with no root
and no special file system, so that every case runs in CI (docs/reliability.md).

* In this process, the OS-error boundary is replaced for one file (``io.open``, which ``pathlib`` opens
  with): a read-only disk (EROFS) refuses the open, a full disk (ENOSPC) takes the open and refuses the
  write half way through it, as the kernel does.
* In a child process, a file-size limit (``resource.setrlimit(RLIMIT_FSIZE)``, ``ulimit -f``) makes the
  kernel itself refuse the checkpoint's writes (EFBIG), deep inside orbax and TensorStore's C++ writer.

Each case exits 74 with one line naming the file and the error, leaves no half-written config, and a
resume once the disk takes writes again ends exactly as the uninterrupted run. The runs are
test_checkpoint's small pendulum config (its compiled programs are in the session's cache), 4 epochs.
"""

from __future__ import annotations

import errno
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from apaa_jax.runs import atomic_write, resume
from apaa_jax.config import build_config
from apaa_jax.runs.loop import train
from apaa_jax.train import main as train_main
from test_checkpoint import ARGS, assert_same_arrays, copy_run, env, restore, rows, steps  # noqa: F401

TOTAL = 800  # 4 epochs of 200 steps, checkpoints at 400 and 800
RUN = [*(arg for arg in ARGS if not arg.startswith("total_steps=")), f"total_steps={TOTAL}"]  # the CLI takes a key once
REMEDY = "the newest complete checkpoint is intact: free space (or make the disk writable), then resume"
REAL_OPEN = io.open


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    assert train(build_config(RUN), run_dir=run_dir, progress=False).finished
    return run_dir


@pytest.fixture(scope="module")
def half_way(tmp_path_factory) -> Path:
    """The run's first 400 steps, ending with its checkpoint at 400 (a run to resume; none may change it)."""
    run_dir = tmp_path_factory.mktemp("half-way") / "run"
    assert train(build_config([*ARGS, "total_steps=400"]), run_dir=run_dir, progress=False).finished
    return run_dir


def assert_resume_ends_as_uninterrupted(run_dir: Path, uninterrupted: Path) -> None:
    assert train(resume.resume_config({"resume": str(run_dir), "total_steps": TOTAL}), progress=False).finished
    assert rows(run_dir) == rows(uninterrupted)
    assert_same_arrays(restore(run_dir, TOTAL)[0], restore(uninterrupted, TOTAL)[0])


class _HalfWritten:
    """A file a full disk took the open of: its first write stores half its data, then fails as the OS does."""

    def __init__(self, fh, code: int):
        self.fh, self.code = fh, code

    def write(self, data):
        self.fh.write(data[: len(data) // 2])
        self.fh.flush()
        raise OSError(self.code, os.strerror(self.code))  # a failed write(2) names no file

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.fh.close()

    def __getattr__(self, name):
        return getattr(self.fh, name)


@pytest.fixture
def refuse(monkeypatch):
    """``refuse(path, code, after=0)``: after ``after`` opens of ``path`` for writing, the disk refuses the next
    ones: EROFS and EACCES at the open, ENOSPC and EDQUOT at the first write (see the module docstring)."""
    real_open = REAL_OPEN

    def arm(path: Path, code: int, after: int = 0):
        opened = []

        def failing_open(file, mode="r", *args, **kwargs):
            if Path(os.fsdecode(file)) != path or not set(mode) & set("wax+"):
                return real_open(file, mode, *args, **kwargs)
            opened.append(mode)
            if len(opened) <= after:
                return real_open(file, mode, *args, **kwargs)
            if code in (errno.EROFS, errno.EACCES):
                raise OSError(code, os.strerror(code), os.fsdecode(file))
            return _HalfWritten(real_open(file, mode, *args, **kwargs), code)

        monkeypatch.setattr(io, "open", failing_open)
        return opened

    return arm


def refused_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "Traceback" not in "\n".join(err)
    return err[-1]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS], ids=errno.errorcode.get)
def test_a_config_the_disk_refuses_exits_74_and_leaves_no_config(code, refuse, tmp_path, capsys):
    """The config is the first file of a run: refused, the directory holds no config (so no run), not even a
    temporary one, and a run started again there needs no ``overwrite``."""
    run_dir = tmp_path / "run"
    refuse(atomic_write.temporary_path(run_dir / "config.yaml"), code)  # the file written, then renamed
    assert train_main([*RUN, f"run_dir={run_dir}"]) == 74
    line = refused_line(capsys)
    assert line == (f"error: writing {run_dir / 'config.yaml'} failed: {os.strerror(code)} "
                    f"({errno.errorcode[code]}); {REMEDY}")
    assert sorted(p.name for p in run_dir.iterdir()) == ["run.lock"]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS], ids=errno.errorcode.get)
def test_a_metrics_row_the_disk_refuses_exits_74_and_resume_ends_as_uninterrupted(code, refuse, half_way, uninterrupted,
                                                                                   tmp_path, capsys, monkeypatch):
    """Resumed from its checkpoint at 400, the run's next row (600) is refused (half of it written, on a full
    disk); resumed again once the disk takes writes, the run cuts the torn row and ends as the uninterrupted one."""
    run_dir = copy_run(half_way, tmp_path / "run")
    metrics = run_dir / "metrics.jsonl"
    opened = refuse(metrics, code)  # the first opened to write: the resume cuts the file back through a temporary one
    assert train_main([f"resume={run_dir}", f"total_steps={TOTAL}"]) == 74
    line = refused_line(capsys)
    assert line == f"error: writing {metrics} failed: {os.strerror(code)} ({errno.errorcode[code]}); {REMEDY}"
    assert len(opened) == 1 and steps(run_dir) == ["400"]
    torn = metrics.read_bytes().split(b"\n")
    assert len(torn) == 3 and (torn[-1] != b"") == (code == errno.ENOSPC)  # 2 rows, and half a row if it wrote
    monkeypatch.setattr(io, "open", REAL_OPEN)  # the disk takes writes again
    assert_resume_ends_as_uninterrupted(run_dir, uninterrupted)


FILE_SIZE_LIMIT = r"""
import resource, sys
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # the kernel refuses any write past it: EFBIG
from apaa_jax.train import main
sys.exit(main(sys.argv[2:]))
"""


def test_a_checkpoint_past_a_file_size_limit_exits_74_and_resume_ends_as_uninterrupted(env, half_way, uninterrupted,
                                                                                        tmp_path):
    """A child limited to files of 16 KiB (the config and the metrics rows fit; TensorStore's data files do
    not) resumes the run at 400 and reaches 800, whose save the kernel refuses inside TensorStore: exit 74,
    one line naming the checkpoint, the one at 400 intact; without the limit the run ends as the uninterrupted one."""
    run_dir = copy_run(half_way, tmp_path / "run")
    reads_the_cache_only = {**env, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1e9"}  # no entry cut off by the limit
    proc = subprocess.run([sys.executable, "-c", FILE_SIZE_LIMIT, str(16 * 1024), f"resume={run_dir}",
                           f"total_steps={TOTAL}"], env=reads_the_cache_only, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 74, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line == (f"error: saving checkpoint {run_dir.absolute() / 'checkpoints' / str(TOTAL)} failed: File too large "
                    f"(EFBIG); the newest complete checkpoint is intact: lift the file-size limit (ulimit -f) or move "
                    f"the run to a file system that takes larger files, then resume")
    assert steps(run_dir) == ["400", "800.orbax-checkpoint-tmp"]  # the save cut off is left unfinalized, unlisted
    assert len(rows(run_dir)) == 4  # the rows came before the save
    restore(run_dir, 400)  # intact
    assert_resume_ends_as_uninterrupted(run_dir, uninterrupted)
    assert steps(run_dir) == ["400", "800"]  # the leftover cleared by the resume's save
