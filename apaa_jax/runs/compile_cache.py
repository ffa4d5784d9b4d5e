"""A persistent XLA compilation cache for the command line: a second launch skips the compiles.

A run of the same config (or one that differs only in keys that do not change the program,
such as ``total_steps``, ``seed`` or ``run_dir``) loads its compiled epoch from disk instead
of compiling it again — on MJX tasks that is most of the time from launch to the first
update. The cache lives in ``$APAA_JAX_CACHE_DIR`` (default ``~/.cache/apaa_jax/xla``);
``APAA_JAX_CACHE_DIR=off`` disables it; a ``JAX_COMPILATION_CACHE_DIR`` already set wins.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["enable_persistent_cache", "DEFAULT_DIR"]

DEFAULT_DIR = Path.home() / ".cache" / "apaa_jax" / "xla"


def enable_persistent_cache(env: dict[str, str] | None = None) -> str | None:
    """Point JAX's compilation cache at the project's directory; returns it (None when off)."""
    env = dict(os.environ) if env is None else env
    if env.get("JAX_COMPILATION_CACHE_DIR"):
        return env["JAX_COMPILATION_CACHE_DIR"]  # JAX reads it itself
    chosen = env.get("APAA_JAX_CACHE_DIR", str(DEFAULT_DIR))
    if chosen.lower() in ("off", "0", "false", "none", ""):
        return None
    try:
        Path(chosen).mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", chosen)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return chosen
