"""Compile a launch's programs at once: init, the epoch and the evaluation, on background threads.

A launch compiles three large programs before its first evaluation: the jitted ``init`` (its
env reset is a whole MJX forward pass), the epoch and the evaluation. Called one after the
other, each waits for the last: the host traces a program (Python, holding the GIL), then XLA
compiles it (C++, the GIL released). ``CompileAhead`` traces and lowers each on the calling
thread from the trainer's abstract state and hands XLA's compile to a worker thread, so the
compiles run beside each other and beside the next trace. The compiled executables land in
JAX's own caches (the in-memory one of each ``jax.jit``, and the persistent one where
``apaa_jax.runs.compile_cache`` enabled it): the ordinary calls that follow find them there and
compile nothing, which a test checks by counting compiles.

A call must wait for its program's compile (``wait``): calling a jitted function while its
compile is still running would compile it a second time.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

__all__ = ["CompileAhead"]


class CompileAhead:
    """Programs being compiled on worker threads, by name; ``wait(name)`` before calling one."""

    def __init__(self, workers: int = 3):
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="apaa-compile")
        self._pending: dict[str, Future] = {}

    def submit(self, name: str, jitted: Any, *abstract_args: Any) -> None:
        """Trace and lower ``jitted`` for ``abstract_args`` (shapes, dtypes and shardings, as the real
        call will have them) here, and compile it on a worker thread."""
        lowered = jitted.lower(*abstract_args)
        self._pending[name] = self._pool.submit(lowered.compile)

    def wait(self, *names: str) -> None:
        """Block until these programs (all submitted ones if none is named) are compiled; a compile
        error is raised here, once."""
        for name in names or list(self._pending):
            future = self._pending.pop(name, None)
            if future is not None:
                future.result()

    def then(self, name: str, call: Callable[[], Any]) -> Callable[[], Any]:
        """``call`` that first waits for ``name``'s compile."""
        def waited():
            self.wait(name)
            return call()
        return waited

    def close(self) -> None:
        """Drop what was not waited for (a failed launch): queued compiles are cancelled, a running
        one finishes on its thread."""
        self._pending.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> "CompileAhead":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
