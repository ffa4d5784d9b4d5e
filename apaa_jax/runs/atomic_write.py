"""Atomic file writes: a reader sees the old file or the new one, never half of one.

Every file the package replaces whole (a run's ``config.yaml`` and its cut-back ``metrics.jsonl``, a
results cell, a report's pages, an answer's JSON, a grid's ``grid.json``, a rendered video) is written
here: to a temporary file beside it (the same folder, so the same file system), which ``os.replace``
then renames over it. A write that fails (a full or read-only disk) removes its temporary file and
raises, the old file intact. Its own module, importing nothing of the package, so that any module
may write through it (the run directory, results and the renderer all do). Nothing is fsynced:
a rename is atomic against a kill of the process, which is what a resume relies on; against a
power cut, only the old or the new file's name is, not the new file's data.

The temporary file is ``.<name>.<pid>.tmp``: hidden, of this process, and ending in ``.tmp`` so that
no reader's ``*.json`` or ``*.yaml`` takes it for a file. A writer that chooses its format from the
file's suffix (ffmpeg) asks for ``keep_suffix``: ``.<name>.<pid>.tmp<suffix>``.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

__all__ = ["temporary_path", "via_temporary", "write_text", "write_bytes", "naming_errors"]


def temporary_path(path: Path | str, keep_suffix: bool = False) -> Path:
    """The temporary file ``via_temporary(path)`` writes before renaming it to ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp" + (path.suffix if keep_suffix else ""))


@contextlib.contextmanager
def naming_errors(path: Path | str, aliases: tuple[Path, ...] = ()) -> Iterator[None]:
    """An OSError raised inside with an errno that names no file (a failed ``write(2)``: a full disk) or
    names one of ``aliases`` (a temporary file) is re-raised naming ``path``, the file being written."""
    try:
        yield
    except OSError as err:
        named = None if err.filename is None else Path(os.fsdecode(err.filename))
        if err.errno is not None and (named is None or named in aliases):  # (an OSError of a message only keeps its text)
            err.filename = str(path)
        raise


@contextlib.contextmanager
def via_temporary(path: Path | str, keep_suffix: bool = False) -> Iterator[Path]:
    """Yields ``temporary_path(path)`` to write; renamed to ``path`` when the block ends without an error.

    The folder of ``path`` is created if missing. On any error (an interrupt too) the temporary file is
    removed and the error re-raised; an OSError about the temporary file names ``path`` instead (``naming_errors``).
    """
    path = Path(path)
    tmp = temporary_path(path, keep_suffix)
    try:
        with naming_errors(path, aliases=(tmp,)):
            path.parent.mkdir(parents=True, exist_ok=True)
            yield tmp
            os.replace(tmp, path)
    except BaseException:  # an interrupt too
        with contextlib.suppress(OSError):  # (the error that brought us here is the one to raise)
            tmp.unlink(missing_ok=True)
        raise


def write_text(path: Path | str, text: str) -> Path:
    """Replace ``path`` with ``text`` atomically (``via_temporary``); returns ``path``."""
    with via_temporary(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes(path: Path | str, data: bytes) -> Path:
    """Replace ``path`` with ``data`` atomically (``via_temporary``); returns ``path``."""
    with via_temporary(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
