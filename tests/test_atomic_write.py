"""apaa_jax.runs.atomic_write: a write that fails at the OS (a full disk at the write, at the rename) leaves the
old file as it was and no temporary file, and its error names the file being written."""

from __future__ import annotations

import errno
import io
import os
from pathlib import Path

import pytest

from apaa_jax.runs import atomic_write

REAL_OPEN = io.open


def full_disk(code: int = errno.ENOSPC):
    return OSError(code, os.strerror(code))  # a failed write(2) names no file


def test_a_write_replaces_the_file_and_leaves_nothing_beside_it(tmp_path):
    path = tmp_path / "sub" / "cell.json"
    assert atomic_write.write_text(path, "old\n") == path  # the folder is created
    atomic_write.write_bytes(path, b"new\n")
    assert path.read_text() == "new\n"
    assert [p.name for p in path.parent.iterdir()] == ["cell.json"]


def test_the_temporary_file_is_hidden_and_ends_in_tmp_unless_its_suffix_is_kept(tmp_path):
    pid = os.getpid()
    assert atomic_write.temporary_path(tmp_path / "a.json") == tmp_path / f".a.json.{pid}.tmp"
    assert atomic_write.temporary_path(tmp_path / "a.mp4", keep_suffix=True) == tmp_path / f".a.mp4.{pid}.tmp.mp4"


def test_a_write_the_disk_refuses_half_way_leaves_the_old_file_and_no_temporary_one(tmp_path, monkeypatch):
    path = tmp_path / "config.yaml"
    path.write_text("old\n")
    tmp = atomic_write.temporary_path(path)

    class HalfWritten(io.TextIOWrapper):
        def write(self, data):
            super().write(data[: len(data) // 2])
            self.flush()
            raise full_disk()

    def failing_open(file, mode="r", *args, **kwargs):
        if Path(os.fsdecode(file)) == tmp and "w" in mode:
            return HalfWritten(REAL_OPEN(file, "wb"))
        return REAL_OPEN(file, mode, *args, **kwargs)

    monkeypatch.setattr(io, "open", failing_open)
    with pytest.raises(OSError) as raised:
        atomic_write.write_text(path, "new text\n")
    assert raised.value.errno == errno.ENOSPC and raised.value.filename == str(path)
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.yaml"]


def test_a_rename_the_os_refuses_leaves_the_old_file_and_no_temporary_one(tmp_path, monkeypatch):
    path = tmp_path / "metrics.jsonl"
    path.write_bytes(b"old\n")

    def refused(src, dst):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(src))

    monkeypatch.setattr(os, "replace", refused)
    with pytest.raises(OSError) as raised:
        atomic_write.write_bytes(path, b"new\n")
    assert raised.value.errno == errno.EROFS and raised.value.filename == str(path)  # not the temporary file's
    assert path.read_bytes() == b"old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]


def test_an_error_inside_the_block_leaves_no_temporary_file_and_is_raised_as_it_is(tmp_path):
    path = tmp_path / "policy.mp4"
    with pytest.raises(KeyboardInterrupt):
        with atomic_write.via_temporary(path, keep_suffix=True) as tmp:
            tmp.write_bytes(b"half a video")
            raise KeyboardInterrupt
    assert not any(tmp_path.iterdir())


def test_an_error_about_another_file_keeps_its_name(tmp_path):
    other = tmp_path / "elsewhere"
    with pytest.raises(OSError) as raised:
        with atomic_write.via_temporary(tmp_path / "a.json"):
            raise OSError(errno.EACCES, os.strerror(errno.EACCES), str(other))
    assert raised.value.filename == str(other)
