"""Compiling ahead (apaa_jax.training.compile_ahead): what a worker thread compiled, the real call reuses.

Compiles are counted from JAX's own log (``jax_log_compiles``), which names every XLA compile,
also one answered by the persistent cache: a program compiled ahead from a wrong abstract
argument (a dtype, a sharding) would show up as a second compile of the same name.
"""

import collections
import contextlib
import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apaa_jax.runs import resume
from apaa_jax.training.compile_ahead import CompileAhead
from apaa_jax.config import build_config
from apaa_jax.runs.loop import train, train_cohort

from conftest import TINY

RUN = {**TINY, "total_steps": 600, "warmup_steps": 200, "eval_every": 200}


@contextlib.contextmanager
def counted_compiles():
    """A Counter of the XLA compiles started inside the block, by program name (``jit(f)``)."""
    counts = collections.Counter()

    class Count(logging.Handler):
        def emit(self, record):
            if match := re.match(r"Finished XLA compilation of (\S+)", record.getMessage()):
                counts[match.group(1)] += 1

    handler, logger = Count(), logging.getLogger("jax._src.dispatch")
    level, propagate = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False  # the log lines are for the count, not the test's output
    try:
        with jax.log_compiles(True):
            yield counts
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate


def test_a_program_compiled_ahead_is_not_compiled_again_by_its_call():
    def doubled_sum(x, y):
        return 2.0 * jnp.sum(x * y)

    jitted = jax.jit(doubled_sum)
    x = np.arange(12, dtype=np.float32).reshape(3, 4)
    with counted_compiles() as counts, CompileAhead() as ahead:
        shape = jax.ShapeDtypeStruct(x.shape, x.dtype)
        ahead.submit("sum", jitted, shape, shape)
        ahead.wait("sum")
        out = jitted(x, x)
    assert float(out) == pytest.approx(2.0 * float(np.sum(x * x)))
    assert counts["jit(doubled_sum)"] == 1


def test_then_waits_for_its_program_and_a_compile_error_is_raised_at_the_wait():
    class Unlowerable:  # ``submit`` lowers on the calling thread: a bad program fails there
        def lower(self):
            raise TypeError("cannot lower")

    with CompileAhead() as ahead:
        with pytest.raises(TypeError, match="cannot lower"):
            ahead.submit("bad", Unlowerable())
        ahead.wait("never submitted")  # nothing to wait for
        assert ahead.then("absent", lambda: 7)() == 7

    class CompileFails:
        def lower(self):
            return self

        def compile(self):
            raise RuntimeError("XLA said no")

    with CompileAhead() as ahead:
        ahead.submit("fails", CompileFails())
        with pytest.raises(RuntimeError, match="XLA said no"):
            ahead.wait()
        ahead.wait()  # raised once; the name is done


def test_training_compiles_init_the_epoch_and_the_evaluation_once_each(tmp_path):
    with counted_compiles() as counts:
        result = train(build_config(RUN), run_dir=tmp_path / "run", progress=False)
    assert len(result.rows) == 3
    assert {name: counts[name] for name in ("jit(init)", "jit(run_epoch)", "jit(evaluate)")} == {
        "jit(init)": 1, "jit(run_epoch)": 1, "jit(evaluate)": 1}
    assert result.trainer.trace_counts == {"run_epoch": 1, "evaluate": 1}

    # A resume takes its state from the checkpoint: no init is compiled (nor run) at all.
    with counted_compiles() as counts:
        resumed = train(resume.resume_config({"resume": str(tmp_path / "run"), "total_steps": 800}),
                        progress=False)
    assert len(resumed.rows) == 4
    assert counts["jit(init)"] == 0 and counts["jit(run_epoch)"] == 1 and counts["jit(evaluate)"] == 1


def test_a_cohort_compiles_its_init_and_epoch_once_and_each_members_evaluation_once():
    with counted_compiles() as counts:
        results = train_cohort([build_config({**RUN, "algo": algo}) for algo in ("apaa", "sac")], write=False)
    assert [len(r.rows) for r in results] == [3, 3]
    assert counts["jit(init_all)"] == 1 and counts["jit(run_epoch)"] == 1
    assert counts["jit(evaluate)"] == 2  # one program per member: APAA's and SAC's
    assert counts["jit(init)"] == 0  # the members' own init is never called
