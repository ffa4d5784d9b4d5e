"""Every error type of the package, in one place.

The modules that raise them hand the names on as before (``apaa_jax.config.ConfigError``,
``apaa_jax.runs.loop.NonFiniteError``, ``apaa_jax.runs.checkpoint.CorruptCheckpoint``,
``apaa_jax.runs.faults.DiskError``, ``apaa_jax.render.RenderError``). This module imports nothing of
the package, so any module may import it.
"""

from __future__ import annotations

import errno
import os

__all__ = ["ConfigError", "CorruptCheckpoint", "DiskError", "NonFiniteError", "RenderError"]


class ConfigError(ValueError):
    """A configuration value that is unknown, of the wrong type or out of range."""


class CorruptCheckpoint(RuntimeError):
    """A checkpoint that cannot be read back as it was written."""


class DiskError(OSError):
    """Writing ``path`` failed for a reason of the disk; ``str`` is one line naming both."""

    def __init__(self, path: os.PathLike | str, code: int, what: str = "writing"):
        self.path, self.what = str(path), what
        super().__init__(code, os.strerror(code))

    def __str__(self) -> str:
        remedy = ("lift the file-size limit (ulimit -f) or move the run to a file system that takes larger files"
                  if self.errno == errno.EFBIG else "free space (or make the disk writable)")
        return (f"{self.what} {self.path} failed: {self.strerror} ({errno.errorcode.get(self.errno, self.errno)}); "
                f"the newest complete checkpoint is intact: {remedy}, then resume")


class NonFiniteError(RuntimeError):
    """A loss or a parameter became NaN or Inf; carries where it happened."""

    def __init__(self, quantity: str, env_steps: int, seeds: list[int]):
        self.quantity, self.env_steps, self.seeds = quantity, env_steps, seeds
        super().__init__(f"non-finite {quantity} in seed(s) {seeds} during the epoch ending at env step "
                         f"{env_steps:,}; stopping (the metrics logged so far are kept)")


class RenderError(RuntimeError):
    """The MP4 cannot be made on this machine: no working GL backend, or no video writer."""
