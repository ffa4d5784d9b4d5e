"""Test hooks: points of a run that a test process can wait for, and hold the run at, instead of
sleeping or polling a clock. Inert unless the variables below are set; nothing else in the package
reads them.

* ``APAA_JAX_TEST_EVENTS=PATH``: each event the run reaches is appended to ``PATH`` as one line
  (a file, a FIFO, or ``/dev/fd/N`` for a pipe the test passes to the child);
* ``APAA_JAX_TEST_HOLD=EVENT``: at ``EVENT`` the run stops where it is until the process is killed
  (SIGKILL, or a second signal's exit at once), so a kill lands exactly there;
* ``APAA_JAX_TEST_PAUSE=EVENT``: at ``EVENT`` the run waits until a signal asks it to stop and that
  signal's window is over (``apaa_jax.runs.signals.BURST_S``: no further signal can be part of its request),
  then goes on, so the signal, and any burst of it, lands exactly there.

The events, in the order a run reaches them:

* ``epoch E done``: the metrics rows of epoch index ``E`` are written; its stop decision and its
  checkpoint come next (``apaa_jax.runs.loop``);
* ``inside save S``: checkpoint ``S`` (env steps per seed) is being written: its temporary
  directory ``S.orbax-checkpoint-tmp`` exists and nothing is finalized (reached only when a hold or a
  pause names it: the hook is an orbax item of its own, added to that save alone;
  ``apaa_jax.runs.checkpoint``);
* ``saved S``: checkpoint ``S`` is complete (``apaa_jax.runs.loop``);
* ``stop requested by SIGNAME``: the first signal was taken (``apaa_jax.runs.signals``);
* ``signal window over``: a further signal of that kind now stops the run at once (``apaa_jax.runs.signals``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import threading
from typing import Any

__all__ = ["EVENTS_VAR", "HOLD_VAR", "PAUSE_VAR", "announce", "reached", "save_items", "signal_window_over"]

EVENTS_VAR, HOLD_VAR, PAUSE_VAR = "APAA_JAX_TEST_EVENTS", "APAA_JAX_TEST_HOLD", "APAA_JAX_TEST_PAUSE"


def announce(event: str) -> None:
    """Append ``event`` to the events file, if one is named; a reader gone is no error of the run."""
    path = os.environ.get(EVENTS_VAR)
    if not path:
        return
    try:
        with open(path, "a") as fh:
            fh.write(event + "\n")
    except OSError:
        pass


_window_over = threading.Event()


def signal_window_over() -> None:
    """What ``apaa_jax.runs.signals`` calls once a first signal's window is over: the event ``signal window
    over``, and a run paused at a hook (``PAUSE_VAR``) goes on."""
    _window_over.set()
    announce("signal window over")


def reached(event: str) -> None:
    """``announce(event)``, then hold or pause there if a variable names it."""
    announce(event)
    if os.environ.get(HOLD_VAR) == event:
        threading.Event().wait()  # until killed
    if os.environ.get(PAUSE_VAR) == event:
        _window_over.wait()  # set once a first signal's window is over (signal_window_over)


def save_items(step: int) -> dict[str, Any]:
    """The orbax items to add to the save of checkpoint ``step``: one that reaches ``inside save
    {step}`` while the others are written, if a hold or a pause names that event; none otherwise."""
    event = f"inside save {step}"
    if event not in (os.environ.get(HOLD_VAR), os.environ.get(PAUSE_VAR)):
        return {}
    return {"zz_test_hook": _reach_in_save()(event)}  # named to sort last: orbax saves items in name order


@functools.cache
def _reach_in_save():
    """The orbax argument type whose handler's save calls ``reached`` (registered once, on first use)."""
    import orbax.checkpoint as ocp

    class Handler(ocp.CheckpointHandler):
        def save(self, directory, args):
            reached(args.event)

        def restore(self, directory, args=None):
            return None

    @ocp.args.register_with_handler(Handler, for_save=True, for_restore=True)
    @dataclasses.dataclass
    class ReachInSave(ocp.args.CheckpointArgs):
        event: str

    return ReachInSave
