"""The registry of tasks: ``EnvSpec``, one task's registration, and the functions that add, remove
and look one up; the factory of a Brax MJX task; and the six built-in registrations (the five Brax
MJX locomotion tasks and the pendulum), at the end, each made as one from outside the package would be.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from apaa_jax.core.registry import Registry
from apaa_jax.envs.pendulum import Pendulum

__all__ = ["EnvSpec", "register_env", "unregister_env", "env_names", "mjx_env_names", "env_spec"]


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """One registered task: ``env=name`` trains on the env ``factory()`` builds.

    - ``factory``: a callable of no arguments that returns one env: ``reset(key)`` and
      ``step(state, action)``, whose states carry the fields of ``brax.envs.base.State`` that
      ``VectorEnv`` reads (``obs``, ``reward``, ``done``, ``pipeline_state``), and ``action_size``.
      ``Pendulum`` is the smallest example.
    - ``action_size``: |A|, the action's length, declared so that a config can be derived from it
      without building the env (``apaa_jax.config.TASK_DERIVED``); ``make_env`` checks it against
      the built env's.
    - ``episode_length``: the task's time limit, in steps (``episode_length=0`` in a config keeps it).
    - ``description``: one line, listed by ``--help``.
    - ``mjx``: a Brax MJX task: it has a MuJoCo solver (``ls_iterations``), a choice of physics
      (``physics=warp``) and a renderer (``apaa_jax.render``), and the reports list it among the tasks.
    """

    name: str
    factory: Callable[[], Any]
    _: dataclasses.KW_ONLY
    action_size: int
    episode_length: int
    description: str = ""
    mjx: bool = False

    def __post_init__(self):
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError(f"env: a task's name is letters, digits, '_' and '-'; got {self.name!r}")
        if not callable(self.factory):
            raise TypeError(f"env {self.name!r}: factory must be a callable that builds the env; got {self.factory!r}")
        for key in ("action_size", "episode_length"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"env {self.name!r}: {key} must be a positive integer; got {value!r}")


_REGISTRY: Registry[EnvSpec] = Registry("env", "env", "unregister_env")


def register_env(spec: EnvSpec) -> EnvSpec:
    """Make ``env=spec.name`` train on ``spec.factory()``; ValueError if the name is taken."""
    return _REGISTRY.add(spec.name, spec)


def unregister_env(name: str) -> EnvSpec:
    """Take task ``name`` out of the registry; returns its registration."""
    return _REGISTRY.remove(name)


def env_names() -> tuple[str, ...]:
    """The registered tasks' names, in the order they were registered."""
    return _REGISTRY.names()


def mjx_env_names() -> tuple[str, ...]:
    """The registered Brax MJX tasks' names (``EnvSpec.mjx``), in the order they were registered."""
    return tuple(spec.name for spec in _REGISTRY if spec.mjx)


def env_spec(name: str) -> EnvSpec:
    """The registration of task ``name``; ValueError naming the registered ones if there is none."""
    return _REGISTRY.get(name)


def _brax(name: str) -> Callable[[], Any]:
    def factory():
        from brax import envs as brax_envs  # imported lazily: brax is slow to import
        try:
            return brax_envs.get_environment(name, backend="mjx")
        except AttributeError as error:
            if "MjModel" not in str(error):
                raise
            raise RuntimeError(f"env: {name} cannot be built: {_mujoco_versions()} do not match ({error}); "
                               "install a matching pair (pip install -U 'mujoco<4.2' 'mujoco-mjx<4.2' gives "
                               "4.1 with 4.1; mujoco 4.0 goes with mujoco-mjx 3.17)") from error
    return factory


def _mujoco_versions() -> str:
    from importlib.metadata import version
    return f"mujoco {version('mujoco')} and mujoco-mjx {version('mujoco-mjx')}"


# The built-in tasks, each registered as one from outside the package would be. A Brax task's action
# size is its model's number of actuators (``make_env`` checks it).
register_env(EnvSpec("ant", _brax("ant"), action_size=8, episode_length=1000, description="Brax Ant (MJX)", mjx=True))
register_env(EnvSpec("halfcheetah", _brax("halfcheetah"), action_size=6, episode_length=1000,
                     description="Brax HalfCheetah (MJX)", mjx=True))
register_env(EnvSpec("hopper", _brax("hopper"), action_size=3, episode_length=1000, description="Brax Hopper (MJX)",
                     mjx=True))
register_env(EnvSpec("walker2d", _brax("walker2d"), action_size=6, episode_length=1000,
                     description="Brax Walker2d (MJX)", mjx=True))
register_env(EnvSpec("humanoid", _brax("humanoid"), action_size=17, episode_length=1000,
                     description="Brax Humanoid (MJX)", mjx=True))
register_env(EnvSpec("pendulum", Pendulum, action_size=Pendulum.action_size, episode_length=200,
                     description="pure-JAX swing-up pendulum (Gym Pendulum-v1 dynamics), for tests"))
