"""One writer per run directory: an OS lock (``fcntl.flock``) on ``RUN_DIR/run.lock``.

The process training into, or resuming, a run directory holds an exclusive lock on that file
for as long as it runs; a second one is refused (``ConfigError``, exit 2) with the holder's pid,
which the file holds as text for that message. The lock, not the file, decides: the OS drops
it when its holder ends, however it ends (a SIGKILL, a crash), so a file left behind by a
killed process blocks nothing. The file is never removed (removing it would let two processes
hold locks on two different files of that name).
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from apaa_jax.core.errors import ConfigError
from apaa_jax.runs.rundir import LOCK_NAME

__all__ = ["LOCK_NAME", "RunLock", "check_unlocked"]


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 64, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    return f"process {text}" if text.isdigit() else "another process"


def _refusal(key: str, run_dir: Path, fd: int) -> ConfigError:
    return ConfigError(f"{key}: {run_dir} is in use by {_holder(fd)}, which is training into it; wait for it to "
                       f"end or stop it (one writer per run directory)")


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise
    return True


def check_unlocked(run_dir: Path | str, key: str = "run_dir") -> None:
    """ConfigError naming ``key`` and the holder's pid if a live process holds ``run_dir``'s lock.
    Reads only: a directory without a lock file is free, and nothing is created."""
    path = Path(run_dir) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        if not _try_lock(fd):
            raise _refusal(key, Path(run_dir), fd)
    finally:
        os.close(fd)  # closing drops a lock this probe took


class RunLock:
    """The lock of ``run_dir`` (created with its parents if missing), held until ``release``
    or the process ends; ConfigError naming ``key`` if another live process holds it."""

    def __init__(self, run_dir: Path | str, key: str = "run_dir"):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        if not _try_lock(self.fd):
            err = _refusal(key, self.run_dir, self.fd)
            os.close(self.fd)
            self.fd = None
            raise err
        try:  # the pid only names the holder in a refusal: a full disk must not stop the run here
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
