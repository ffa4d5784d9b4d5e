"""Disk faults a run turns into one line and an exit code instead of a traceback.

A save (a checkpoint, a metrics row, the config) that fails because the disk is full, read-only
or not writable, or because the file outgrew a file-size limit (ENOSPC, EDQUOT, EROFS, EACCES, EPERM,
EFBIG: ``ulimit -f``, or a file system's largest file) is a ``DiskError``: the command line prints
the path and the error and exits ``EXIT_DISK`` (74, EX_IOERR). Orbax and TensorStore wrap the
OSError (or only repeat its text), so ``disk_error`` looks through the chain of causes and the
messages.
"""

from __future__ import annotations

import errno
import os

from apaa_jax.core.errors import DiskError

__all__ = ["EXIT_DISK", "DiskError", "disk_error", "as_disk_error", "short"]

EXIT_DISK = 74

DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG)
_TEXTS = {os.strerror(e): e for e in DISK_ERRNOS}  # "No space left on device", ...


def disk_error(err: BaseException) -> int | None:
    """The errno of the disk fault behind ``err`` (its chain of causes and contexts included), or None."""
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OSError) and err.errno in DISK_ERRNOS:
            return err.errno
        text = str(err)
        for needle, code in _TEXTS.items():
            if needle in text:
                return code
        err = err.__cause__ or err.__context__
    return None


def short(err: BaseException, limit: int = 200) -> str:
    """``Type: first line of the message``, at most ``limit`` characters: TensorStore's errors embed
    their whole spec (a thousand lines), which a warning must not repeat."""
    lines = str(err).strip().splitlines()
    text = f"{type(err).__name__}: {lines[0] if lines else ''}".rstrip(": ")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def as_disk_error(err: OSError, where: os.PathLike | str = "") -> DiskError | None:
    """``err`` as a ``DiskError`` (itself if it is one) if a disk fault is behind it, else None."""
    if isinstance(err, DiskError):
        return err
    code = disk_error(err)
    return None if code is None else DiskError(err.filename or where or "the run directory", code)
