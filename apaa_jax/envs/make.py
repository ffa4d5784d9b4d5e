"""A registered task built as a ``VectorEnv`` with a run's settings (``make_env``), and the checks of
those settings against the task's registration, which the config's ``validate`` asks too."""

from __future__ import annotations

from typing import Any

from apaa_jax.envs.physics import PHYSICS, use_physics, warp_missing
from apaa_jax.envs.registry import env_names, env_spec, mjx_env_names
from apaa_jax.envs.vector import VectorEnv

__all__ = ["make_env", "set_ls_iterations", "ls_iterations_error", "physics_error"]


def set_ls_iterations(env: Any, ls_iterations: int) -> None:
    """Cap the line search of the task's MuJoCo solver at ``ls_iterations`` per solver iteration.

    MJX runs its line search as a ``scan`` of ``ls_iterations`` steps whose finished steps are
    no-ops; under ``vmap`` every step is computed for every env, so the cap, not the steps a
    line search needs, sets the cost (MuJoCo's default is 50; Brax's ant and humanoid use 4). A cap
    above what the line search needs changes nothing: ``benchmarks/bench_env_step.py``
    measures both the cost and the one-step deviation from the task's own setting.
    """
    env.sys = env.sys.tree_replace({"opt.ls_iterations": int(ls_iterations)})


def ls_iterations_error(name: str, ls_iterations: int) -> str | None:
    """Why ``ls_iterations`` cannot be set for the task ``name`` (a one-line message), or None."""
    if ls_iterations and name in env_names() and not env_spec(name).mjx:
        return (f"ls_iterations: {name} has no MuJoCo solver; allowed only for "
                f"{', '.join(mjx_env_names())} (0 keeps the task's own)")
    return None


def physics_error(name: str, physics: str) -> str | None:
    """Why the task ``name`` cannot run on ``physics`` (a one-line message), or None."""
    if physics not in PHYSICS:
        return f"physics: must be one of {', '.join(PHYSICS)}; got {physics!r}"
    if physics == "warp" and name in env_names() and not env_spec(name).mjx:
        return (f"physics: warp is MJX's Warp implementation; {name} has no MJX physics; allowed for "
                f"{', '.join(mjx_env_names())}")
    if physics == "warp":
        return warp_missing()
    return None


def make_env(name: str, episode_length: int = 0, ls_iterations: int = 0, start_pool: int = 0,
             physics: str = "jax") -> VectorEnv:
    """The task ``name`` as a ``VectorEnv``; ``episode_length`` 0 keeps the task's own limit,
    ``ls_iterations`` 0 its solver's line search (``set_ls_iterations``; MJX tasks only),
    ``start_pool`` 0 a fresh reset per episode (``VectorEnv.auto_reset``) and ``physics`` the
    implementation of MJX that steps it (``apaa_jax.envs.physics``; MJX tasks only)."""
    spec = env_spec(name)
    if error := ls_iterations_error(name, ls_iterations) or physics_error(name, physics):
        raise ValueError(error)
    env = spec.factory()
    if int(env.action_size) != spec.action_size:
        raise ValueError(f"env: {name} is registered with action_size {spec.action_size}, but its env's is "
                         f"{int(env.action_size)}; register the env's own (EnvSpec.action_size)")
    if ls_iterations:
        set_ls_iterations(env, ls_iterations)
    if spec.mjx:
        use_physics(env, physics)
    return VectorEnv(env, episode_length or spec.episode_length, name, start_pool)
