"""Stopping a run cleanly at an epoch boundary: on SIGTERM (a preemption, a batch system's time
limit) or SIGINT (Ctrl-C), or before its own time limit (``stop_after_epoch``).

``graceful_stop()`` (a context manager the command lines enter) catches both: the first asks the
run to stop at the next epoch boundary, where it saves a checkpoint and exits ``EXIT_INTERRUPTED``
(75, EX_TEMPFAIL: try again later, with ``resume=``); a second one exits at once with the same
code, leaving the newest complete checkpoint (a save it cuts off is never listed).

A Python signal handler runs only between bytecodes of the main thread, which is inside XLA for
most of an epoch; so the C-level handler writes the signal's number to a pipe
(``signal.set_wakeup_fd``) and a daemon thread reading it acts at once. Outside ``graceful_stop``
nothing is installed and ``stop_requested()`` is False (a notebook's Ctrl-C stays a KeyboardInterrupt).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import Callable, Iterator

from apaa_jax.distributed import agreed

__all__ = ["EXIT_INTERRUPTED", "graceful_stop", "stop_requested", "request_stop", "signal_name", "stop_after_epoch"]

EXIT_INTERRUPTED = 75
SIGNALS = (signal.SIGTERM, signal.SIGINT)

_requested = threading.Event()
_received: list[int] = []


def stop_requested() -> bool:
    """Has a first signal asked the run to stop at the next epoch boundary?"""
    return _requested.is_set()


def stop_after_epoch(epoch: int, num_epochs: int, *, elapsed_s: float, epoch_s: float,
                     time_limit_s: float | None) -> bool:
    """Should the run stop after epoch index ``epoch`` (not its last), saving a checkpoint? Yes if the
    next epoch, as long as this one (``epoch_s``), would end past ``time_limit_s`` of the run's wall
    time (``elapsed_s`` so far), or a signal asked (``stop_requested``). All processes decide
    together, as process 0 does."""
    if epoch + 1 >= num_epochs:
        return False
    return agreed(time_limit_s is not None and elapsed_s + epoch_s > time_limit_s) or agreed(stop_requested())


def request_stop() -> None:
    """What a first signal does (also for tests and for callers that stop a run themselves)."""
    _requested.set()


def signal_name(signum: int | None = None) -> str:
    """The name of ``signum`` (default: the first signal received), e.g. ``SIGTERM``."""
    if signum is None:
        signum = _received[0] if _received else signal.SIGTERM
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _watch(fd: int, on_first: Callable[[int], None], on_second: Callable[[int], None]) -> None:
    with contextlib.closing(_Fd(fd)):
        _read_signals(fd, on_first, on_second)


class _Fd(int):
    def close(self) -> None:
        os.close(self)


def _read_signals(fd: int, on_first: Callable[[int], None], on_second: Callable[[int], None]) -> None:
    while True:
        try:
            data = os.read(fd, 64)
        except OSError:
            return
        if not data:
            return
        for signum in data:
            if signum not in SIGNALS:
                continue
            _received.append(signum)
            if len(_received) == 1:
                _requested.set()
                on_first(signum)
            else:
                on_second(signum)


def _say_first(signum: int) -> None:
    print(f"\n{signal_name(signum)}: stopping after this epoch with a checkpoint; send it again to stop at "
          f"once (the newest complete checkpoint stays)", file=sys.stderr, flush=True)


def _exit_now(signum: int) -> None:
    print(f"{signal_name(signum)} again: stopping now, without a new checkpoint", file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


@contextlib.contextmanager
def graceful_stop(on_first: Callable[[int], None] = _say_first,
                  on_second: Callable[[int], None] = _exit_now) -> Iterator[None]:
    """Within it, SIGTERM and SIGINT call ``on_first`` (after ``stop_requested()`` turns True), then
    ``on_second`` for each later one (by default: exit at once with ``EXIT_INTERRUPTED``).
    Only in the main thread; elsewhere it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    previous = {s: signal.signal(s, lambda *_: None) for s in SIGNALS}  # Python handlers: the C one writes the fd
    old_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    threading.Thread(target=_watch, args=(read_fd, on_first, on_second), name="apaa_jax-signals",
                     daemon=True).start()
    try:
        yield
    finally:
        if _requested.is_set():  # stopping: a second signal, up to the process's very end, still exits at once
            return
        signal.set_wakeup_fd(old_fd)
        for s, handler in previous.items():
            signal.signal(s, handler)
        os.close(write_fd)  # the watcher reads EOF and ends
