"""Stopping a run cleanly at an epoch boundary: on SIGTERM (a preemption, a batch system's time
limit, GNU ``timeout``) or SIGINT (Ctrl-C), or before its own time limit (``stop_after_epoch``).

``graceful_stop()`` (a context manager the command lines enter) catches both. The first signal asks
the run to stop at the next epoch boundary, where it saves a checkpoint and exits
``EXIT_INTERRUPTED`` (75, EX_TEMPFAIL: try again later, with ``resume=``). One request often comes
as a burst of signals: GNU ``timeout`` signals the child and then the child's whole process group
(two signals microseconds apart), a batch system signals every process of a job step, and a
wrapper (``srun``, ``mpirun``, a shell's ``trap``, a container's init) passes on what it receives
while the group gets it too. So further signals of the first one's kind within ``BURST_S`` of it
count as that same request; a signal after that window (or one of the other kind) stops the run at
once with the same code, leaving the newest complete checkpoint (a save it cuts off is never listed).

``BURST_S`` is one second. A burst's signals come microseconds (``timeout``'s two ``kill`` calls) to
milliseconds apart (a forwarding process's wake-up and ``kill``; tens of milliseconds on a loaded
host), two orders of magnitude inside it; a deliberate second signal comes later: a person pressing
Ctrl-C again after reading the first message takes more than a second, and a scheduler's next step
is seconds to minutes away (Slurm's ``KillWait``, 30 s by default, ends in SIGKILL, which needs no
window). A Ctrl-C pressed twice within the second is one request; the first message says when a
second one counts.

A Python signal handler runs only between bytecodes of the main thread, which is inside XLA for
most of an epoch; so the C-level handler writes the signal's number to a pipe
(``signal.set_wakeup_fd``) and a daemon thread reading it acts at once. Outside ``graceful_stop``
nothing is installed and ``stop_requested()`` is False (a notebook's Ctrl-C stays a KeyboardInterrupt).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
import time
from typing import Callable, Iterator

from apaa_jax.runs import testhooks
from apaa_jax.runs.distributed import agreed

__all__ = ["EXIT_INTERRUPTED", "BURST_S", "graceful_stop", "stop_requested", "request_stop", "signal_name",
           "same_request", "stop_now_hint", "stop_after_epoch"]

EXIT_INTERRUPTED = 75
SIGNALS = (signal.SIGTERM, signal.SIGINT)
BURST_S = 1.0  # signals of the first one's kind within this many seconds of it are the same request

_requested = threading.Event()
_received: list[tuple[int, float]] = []  # (signal number, time.monotonic()) of every signal taken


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
        signum = _received[0][0] if _received else signal.SIGTERM
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def stop_now_hint() -> str:
    """How a later signal stops at once, for the first signal's message."""
    return f"to stop at once instead, send it again {BURST_S:g} s or more after this one"


def _since_first() -> float:
    return _received[-1][1] - _received[0][1]


def same_request(first: tuple[int, float], signum: int, at: float) -> bool:
    """Is signal ``signum``, taken at ``at``, part of the request of ``first`` (its signal number and
    time, ``time.monotonic()``)? Yes if it is of that kind and within ``BURST_S`` of it."""
    return signum == first[0] and at - first[1] < BURST_S


def _watch(fd: int, on_first: Callable[[int], None], on_second: Callable[[int], None]) -> None:
    try:
        _read_signals(fd, on_first, on_second)
    finally:
        os.close(fd)


def _read_signals(fd: int, on_first: Callable[[int], None], on_second: Callable[[int], None]) -> None:
    window_ends = None  # while the first signal's window is open: when it closes (time.monotonic())
    while True:
        timeout = None if window_ends is None else max(0.0, window_ends - time.monotonic())
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            data = os.read(fd, 64) if ready else None
        except OSError:
            return
        if data is None:
            window_ends = None
            testhooks.signal_window_over()  # a further signal now stops at once
            continue
        if not data:
            return
        now = time.monotonic()
        for signum in data:
            if signum not in SIGNALS:
                continue
            burst = bool(_received) and same_request(_received[0], signum, now)
            _received.append((signum, now))
            if len(_received) == 1:
                window_ends = now + BURST_S
                _requested.set()
                on_first(signum)
                testhooks.announce(f"stop requested by {signal_name(signum)}")
            elif burst:
                _say_burst(signum)
            else:
                on_second(signum)


def _say_first(signum: int) -> None:
    print(f"\n{signal_name(signum)}: stopping after this epoch with a checkpoint; {stop_now_hint()} "
          f"(the newest complete checkpoint stays)", file=sys.stderr, flush=True)


def _say_burst(signum: int) -> None:
    print(f"{signal_name(signum)} again, {_since_first() * 1e3:.1f} ms after the first: the same request "
          f"(signals of one kind within {BURST_S:g} s of the first count once)", file=sys.stderr, flush=True)


def _exit_now(signum: int) -> None:
    print(f"{signal_name(signum)} again, {_since_first():.1f} s after the first: stopping now, without a new "
          f"checkpoint; a resume continues from the newest complete checkpoint and drops the metrics rows "
          f"written after it (no checkpoint holds the state they came from; it computes them again, "
          f"bit-identically)", file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


@contextlib.contextmanager
def graceful_stop(on_first: Callable[[int], None] = _say_first,
                  on_second: Callable[[int], None] = _exit_now) -> Iterator[None]:
    """Within it, SIGTERM and SIGINT call ``on_first`` (after ``stop_requested()`` turns True), then,
    for each later one that is not part of the first one's burst (``BURST_S``), ``on_second`` (by
    default: exit at once with ``EXIT_INTERRUPTED``); a burst's further signals are told on stderr.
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
