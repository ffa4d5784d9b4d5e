"""Shared test settings: small networks and budgets on the cheap pendulum env."""

import atexit
import functools
import os
import shutil
import tempfile

# One persistent XLA cache per test session, inherited by the subprocesses the tests start:
# a program compiled by one test (or process) is not compiled again by the next. A cache
# made here is removed when the session ends; one given in the environment is kept.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="apaa-jax-xla-cache-")
    atexit.register(functools.partial(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

import jax  # noqa: E402  (after the environment, which jax reads at import)

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

TINY = {
    "env": "pendulum",
    "agent.hidden_sizes": "32,32",
    "batch_size": 64,
    "buffer_size": 5000,
    "eval_episodes": 2,
    "tensorboard": False,
}

# The learning test's settings: APAA reaches about -250 in 8,000 steps (~40 s on 2 CPU cores).
LEARN = {
    "env": "pendulum",
    "total_steps": 8000,
    "warmup_steps": 1000,
    "eval_every": 2000,
    "eval_episodes": 10,
    "batch_size": 128,
    "buffer_size": 20000,
    "tensorboard": False,
    "agent.hidden_sizes": "64,64",
}
# A random policy scores about -1,200 to -1,500 per 200-step pendulum episode (checked in test_trainer).
LEARNED_RETURN = -600.0
