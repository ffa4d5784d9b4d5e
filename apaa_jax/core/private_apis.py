"""Every private API of a library the package reaches, and the removed public one that Brax still calls,
each behind one small function here.

JAX, Brax and MuJoCo's MJX keep these names out of their public interfaces, so a release may change
them without notice; keeping each access in one place means an upgrade that breaks one breaks here,
with a docstring that says what the function reaches, why no public API does the job, the versions
it was tested with and what fails if it changes. Tested versions: jax 0.10.2, brax 0.14.2, mujoco
and mujoco-mjx 4.1.0 on the development CPU; jax 0.11.2 (CUDA), brax 0.14.2, mujoco 4.0.1 and
mujoco-mjx 3.17.0 on the GPU machines (BENCHMARKS.md). The MuJoCo Warp functions run only with
``physics=warp``, which only the GPU machines have installed (``tests/test_warp_adapter.py`` runs
them on the CPU against a stand-in for MuJoCo Warp).

Nothing here imports Brax or MuJoCo at import time: the modules that need them import them lazily.
"""

from __future__ import annotations

from typing import Any, Callable

import jax

__all__ = ["jit_cache_size", "restore_device_put_replicated", "brax_pipeline", "set_brax_pipeline", "brax_n_frames", "mjx_normalize",
           "WARP_IMPL_FIELD", "warp_impl", "with_warp_impl"]


# --------------------------------------------------------------------------- jax


def jit_cache_size(jitted: Callable) -> int:
    """The programs ``jax.jit``'s function ``jitted`` holds: one per distinct argument signature it
    was traced for, so a retrace adds one.

    Reaches ``_cache_size()``, a private method of jax's ``PjitFunction`` (jax 0.10.2, 0.11.2). No
    public API counts a function's traces; ``Trainer.trace_counts`` and ``Cohort.trace_counts`` report
    it (the run's "compiles once" check and its tests), and ``benchmarks/bench_train.py`` asserts the
    epoch it times was traced once. If it goes, those raise AttributeError here."""
    return jitted._cache_size()


def restore_device_put_replicated() -> None:
    """Give jax back ``jax.device_put_replicated`` (where it lacks it) for Brax's own training functions.

    Brax 0.14.2's ``brax.training`` (its SAC and PPO, the peers of ours) calls it, and jax 0.11 removed it
    (jax 0.10.2 has it: nothing changes there). It is aliased to what it did: the tree put on the devices
    stacked along a new leading device axis. ``apaa_jax.studies.time_to_return``'s Brax runs and
    ``benchmarks/peer_brax_sac.py`` call this first; without it their first training step raises
    AttributeError on jax 0.11."""
    if hasattr(jax, "device_put_replicated"):
        return
    import jax.numpy as jnp

    def device_put_replicated(x, devices):
        return jax.tree.map(lambda leaf: jax.device_put(jnp.broadcast_to(leaf, (len(devices), *jnp.shape(leaf)))), x)

    jax.device_put_replicated = device_put_replicated


# --------------------------------------------------------------------------- brax


def brax_pipeline(env: Any) -> Any:
    """The physics pipeline (a module or an object with ``init`` and ``step``) a Brax ``PipelineEnv``
    steps with.

    Reaches ``PipelineEnv._pipeline`` (brax 0.14.2: set in ``__init__`` from the ``backend``
    argument; ``pipeline_init`` and ``pipeline_step`` call its ``init`` and ``step``). Brax takes
    no pipeline as an argument (only a backend name of its own), so swapping MJX's JAX physics for
    its Warp one (``physics.use_physics``) replaces it. If Brax renames it, ``set_brax_pipeline``
    adds an attribute nothing reads: ``physics=warp`` would silently run the JAX physics, which
    ``tests/test_warp_adapter.py`` catches (it asserts the Warp pipeline is the one stepping)."""
    return env._pipeline


def set_brax_pipeline(env: Any, pipeline: Any) -> None:
    """Make the Brax ``PipelineEnv`` ``env`` step with ``pipeline`` (``brax_pipeline``, which says why)."""
    if not hasattr(env, "_pipeline"):
        raise TypeError(f"{type(env).__name__} has no _pipeline: this Brax version keeps its physics elsewhere")
    env._pipeline = pipeline


def brax_n_frames(env: Any) -> int:
    """Physics steps a Brax ``PipelineEnv`` takes per env step.

    Reaches ``PipelineEnv._n_frames`` (brax 0.14.2: the ``n_frames`` argument; the public ``dt`` is
    ``sys.opt.timestep * _n_frames``, a traced float). Only ``benchmarks/bench_env_step.py``'s rows
    record it; if it goes, that benchmark raises AttributeError."""
    return int(env._n_frames)


# --------------------------------------------------------------------------- mujoco mjx


def mjx_normalize(x: jax.Array) -> jax.Array:
    """``x`` normalised as MJX's JAX kinematics normalises the free and ball joints' quaternions it
    writes back to ``qpos`` (``mujoco.mjx._src.smooth.kinematics``).

    Reaches ``mujoco.mjx._src.math.normalize`` (mujoco-mjx 3.17.0, 4.1.0). Its own function, not
    ``x / norm(x)``, so that the Warp physics' reset gives the bit-identical observation the JAX
    physics gives (``tests/test_warp_adapter.py``); MJX exports no normaliser. If it moves, the
    import fails at the first Warp reset (ImportError)."""
    from mujoco.mjx._src import math
    return math.normalize(x)


# The private dataclass field of MJX's ``Option`` and ``Data`` that holds an implementation's own fields
# (``warp_impl``); ``physics._option_key`` and ``physics._mj_model`` skip it, as no ``MjModel`` option.
WARP_IMPL_FIELD = "_impl"


def warp_impl(x: Any) -> Any:
    """The implementation-specific fields of an MJX ``Model``'s ``opt`` or a ``Data``: with
    ``impl="warp"``, MuJoCo Warp's ``OptionWarp`` or ``DataWarp`` (the per-world arrays, the contact
    buffer and its sizes ``naconmax``, ``naccdmax``, ``nworld``, the ``warn_overflow`` mask).

    Reaches the private field ``_impl`` of MJX's ``Option`` and ``Data`` dataclasses (mujoco-mjx
    3.17.0, 4.1.0). MJX has no public access to them, and ``physics.WarpPipeline`` must set the
    contact buffer's size and world count per call, carry only the per-world fields and quiet the
    solver-limit warning. If it changes, every Warp reset and step fails (AttributeError or a
    ``replace`` of an unknown field)."""
    return getattr(x, WARP_IMPL_FIELD)


def with_warp_impl(x: Any, impl: Any) -> Any:
    """``x`` (an MJX ``Option`` or ``Data``) with its implementation fields ``impl`` (``warp_impl``,
    which says why and what fails)."""
    return x.replace(**{WARP_IMPL_FIELD: impl})

