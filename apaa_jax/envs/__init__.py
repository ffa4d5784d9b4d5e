"""Environments: the registry of tasks (the five Brax/MJX locomotion tasks and a cheap pendulum for
tests), and vectorised stepping with auto-reset that keeps each episode's real last observation.

A task is an ``EnvSpec`` registered by ``register_env``: its name, how to build it, its action size
and its time limit. ``register_env(EnvSpec(...))`` is the one line that makes
``python -m apaa_jax.train env=NAME`` train on it, also from outside the package
(docs/architecture.md#adding-a-task); ``unregister_env(NAME)`` takes it back. ``ENV_NAMES`` and
``MJX_ENV_NAMES`` are the registered names, read at each access.

The package's modules, one job each: ``registry`` (``EnvSpec``, the registry and the built-in
tasks), ``pendulum`` (the pure-JAX demo task), ``vector`` (``VectorEnv``: stepping a batch of envs
with auto-reset and the start pool), ``make`` (``make_env``: a registered task as a ``VectorEnv``
with a run's settings, and their checks) and ``physics`` (MJX's physics, JAX or Warp). This module
names what they offer.
"""

from __future__ import annotations

from apaa_jax.envs.make import ls_iterations_error, make_env, physics_error, set_ls_iterations
from apaa_jax.envs.pendulum import Pendulum
from apaa_jax.envs.registry import EnvSpec, env_names, env_spec, mjx_env_names, register_env, unregister_env
from apaa_jax.envs.vector import EnvState, PooledEnvState, StepInfo, VectorEnv, select_envs, strongly_typed

# ENV_NAMES and MJX_ENV_NAMES come from the module's __getattr__, which the linter does not follow.
__all__ = ["ENV_NAMES", "MJX_ENV_NAMES", "EnvSpec", "register_env", "unregister_env", "env_names", "mjx_env_names",  # noqa: F822
           "env_spec", "EnvState", "PooledEnvState", "StepInfo", "VectorEnv", "make_env", "set_ls_iterations",
           "ls_iterations_error", "physics_error", "select_envs", "strongly_typed", "Pendulum"]


def __getattr__(name: str):
    """``ENV_NAMES`` and ``MJX_ENV_NAMES``: the registered tasks and the MJX ones among them, read at
    each access (also after a ``register_env`` from outside)."""
    if name == "ENV_NAMES":
        return env_names()
    if name == "MJX_ENV_NAMES":
        return mjx_env_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
