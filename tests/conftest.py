"""Shared test settings: small networks and budgets on the cheap pendulum env, the tiny MJX task
runs, and the persistent XLA cache every test (and every subprocess a test starts) shares."""

import atexit
import dataclasses
import functools
import os
import shutil
import tempfile
import zlib

# One persistent XLA cache per test session, inherited by the subprocesses the tests start:
# a program compiled by one test (or process) is not compiled again by the next. A cache
# made here is removed when the session ends; one given in the environment is kept.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="apaa-jax-xla-cache-")
    atexit.register(functools.partial(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

# The suite is compile-bound (small programs, each run a few times), so LLVM's backend runs at -O0:
# its kernels compile faster by more than they then run slower (the whole suite takes about a fifth less).
# Subprocesses inherit it (test_sharding's set XLA_FLAGS of their own, so they compile at the default level);
# a level given in XLA_FLAGS is kept.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax  # noqa: E402  (after the environment, which jax reads at import)
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

TINY = {
    "preset": "none",  # the bare field values: every test names what it changes
    "env": "pendulum",
    "agent.hidden_sizes": "32,32",
    "batch_size": 64,
    "buffer_size": 5000,
    "eval_episodes": 2,
    "tensorboard": False,
}

def stable_seed(name: str) -> int:
    """The first seed of a learning test: the CRC-32 of ``name`` (the same on every run, machine and Python,
    unlike ``hash``), in [0, 2**32 - 16] so that ``seed + num_seeds - 1`` stays a uint32. It bears no relation
    to the seeds the settings were chosen on (0-5); a test renamed draws new seeds."""
    return zlib.crc32(name.encode()) % (2**32 - 16)


# The pendulum learning tests' settings, the same for every algorithm and variant (APAA's in test_trainer, each
# baseline's in test_baselines, the c51 critics' in test_distributional, bf16's in test_precision): three seeds
# from stable_seed("LEARN") vmapped in one run, 10,000 env steps each; the bar is on the median of the three
# final evaluation returns (each the mean of 10 episodes). The settings were chosen on seeds 0-5; on these
# (2,673,499,884 + 0, 1, 2) the final returns were: apaa -213, -158, -525; sac -162, -149, -704; sac_t -161,
# -171, -837; brac -162, -150, -789; td3 -722, -161, -192; ddpg -149, -148, -337; with c51 critics on
# [-1000, 0] apaa -162, -146, -198 and sac -164, -159, -266; apaa in bf16 -214, -157, -783. At 8,000 steps
# some seeds are still near -800 to -1,500.
LEARN = {
    "preset": "none",
    "env": "pendulum",
    "seed": stable_seed("LEARN"),
    "num_seeds": 3,
    "total_steps": 10000,
    "warmup_steps": 1000,
    "eval_every": 2000,
    "eval_episodes": 10,
    "batch_size": 128,
    "buffer_size": 20000,
    "tensorboard": False,
    "agent.hidden_sizes": "64,64",
}
# A random policy's evaluation (the mean of 10 episodes of 200 steps) is about -1,220 and no better than about
# -1,010 in 64 draws; a constant torque's no better than about -960 (action 0; test_trainer checks both).
LEARNED_RETURN = -600.0


def median_final_return(result) -> float:
    """The median over seeds of a run's final evaluation return (each seed's mean over its episodes)."""
    import numpy as np

    return float(np.median(result.rows[-1]["eval_return"]))

# The tiny MJX run of every task test (tests/test_tasks.py); render's tests and the quickstart
# notebook's tiny mode train exactly this hopper, so CI compiles its programs once.
TINY_TASK = {"preset": "none", "num_envs": 2, "total_steps": 200, "warmup_steps": 100, "eval_every": 100, "eval_episodes": 2,
             "episode_length": 50, "batch_size": 32, "buffer_size": 1000, "tensorboard": False,
             "agent.hidden_sizes": "32,32"}


def pytest_collection_modifyitems(session, config, items):
    """Run the notebooks last: their kernels are fresh processes that then find every program the
    in-process tests compiled (the tiny hopper's training, evaluation and rollout) in the cache."""
    items.sort(key=lambda item: item.path.name == "test_notebooks.py")  # stable: the rest keep their order


@dataclasses.dataclass(frozen=True)
class TinyRun:
    """A finished tiny training run, and its trainer's trace counts when training ended
    (later calls into the trainer, from other tests, may trace again)."""

    result: object  # apaa_jax.runs.loop.TrainResult
    trace_counts: dict


def train_tiny_task(env: str, run_dir, **overrides) -> TinyRun:
    """Train the tiny run of ``env``, tracing from empty in-memory trace caches as a fresh process does.

    A program's persistent-cache key hashes its lowered module, and how jax outlines shared helpers
    (``jnp.where``, ``remainder``, ...) into private functions depends on what the process traced
    before: the tiny hopper lowered after a hundred pendulum tests differs in text from the same
    hopper lowered by a fresh process (the quickstart notebook's kernel), and would miss the cache.
    (Clearing before every test would recompile every small program the tests share: slower.)
    """
    from apaa_jax.config import build_config
    from apaa_jax.runs.loop import train

    jax.clear_caches()
    result = train(build_config({"env": env, **TINY_TASK, **overrides}), run_dir=run_dir, progress=False)
    return TinyRun(result, dict(result.trainer.trace_counts))


@pytest.fixture(scope="session")
def tiny_hopper(tmp_path_factory) -> TinyRun:
    """The tiny hopper run, trained once per session for test_tasks and test_render; no test may
    write into its run directory. MuJoCo's GL backend is chosen first (for render's in-process MP4:
    it takes effect only if nothing imported MuJoCo yet) and the variable is put back after."""
    from apaa_jax import render

    before = os.environ.get("MUJOCO_GL")
    render.choose_gl_backend()
    try:
        return train_tiny_task("hopper", tmp_path_factory.mktemp("tiny-hopper") / "run")
    finally:
        if before is None:
            os.environ.pop("MUJOCO_GL", None)
        else:
            os.environ["MUJOCO_GL"] = before
