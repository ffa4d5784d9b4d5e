"""Environments: the registry of tasks (the five Brax/MJX locomotion tasks and a cheap pendulum for
tests), and vectorised stepping with auto-reset that keeps each episode's real last observation.

A task is an ``EnvSpec`` registered by ``register_env``: its name, how to build it, its action size
and its time limit. ``register_env(EnvSpec(...))`` is the one line that makes
``python -m apaa_jax.train env=NAME`` train on it, also from outside the package
(docs/architecture.md#adding-a-task); ``unregister_env(NAME)`` takes it back. ``ENV_NAMES`` and
``MJX_ENV_NAMES`` are the registered names, read at each access.

``VectorEnv.step`` works on states with any leading batch shape (e.g. [seeds, envs]): it
steps every env, stores (s, a, r, s', terminal, truncated) with s' the true successor, tells a true
termination (``terminal``, no bootstrap) from a time-limit truncation (``truncated``,
bootstrapped), and resets the finished envs. The reset runs under ``lax.cond`` on "any env
finished", so a step where no episode ends pays no reset. Every carried leaf keeps the
dtype it had after ``reset`` (no weak types), so a scan over steps compiles once.

With ``start_pool=M`` each env draws M initial states from the task's reset distribution when
it is first reset and starts every later episode from one of them, picked uniformly: the
epoch's program then holds no reset of the simulator (a large part of the epoch's compile for
MJX's humanoid; BENCHMARKS.md). 0, the default, resets afresh.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from apaa_jax.core.registry import Registry
from apaa_jax.core.types import Transition
from apaa_jax.envs.physics import PHYSICS, use_physics, warp_missing

# ENV_NAMES and MJX_ENV_NAMES come from the module's __getattr__, which the linter does not follow.
__all__ = ["ENV_NAMES", "MJX_ENV_NAMES", "EnvSpec", "register_env", "unregister_env", "env_names", "mjx_env_names",  # noqa: F822
           "env_spec", "EnvState", "PooledEnvState", "StepInfo", "VectorEnv", "make_env", "set_ls_iterations",
           "ls_iterations_error", "physics_error", "select_envs", "strongly_typed", "Pendulum"]


# --------------------------------------------------------------------------- a cheap env


@struct.dataclass
class _SimpleState:
    """Matches the fields of ``brax.envs.base.State`` that the wrapper reads."""

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)


class Pendulum:
    """Swing-up pendulum with the dynamics and reward of Gym's Pendulum-v1, in pure JAX.

    obs = (cos θ, sin θ, θ̇); action in [−1, 1] scaled to a torque of ±2; reward
    −(θ² + 0.1·θ̇² + 0.001·u²); never terminates (only truncated by the time limit).
    A random policy scores about −1,200 per 200-step episode; a swung-up one about −150.
    Compiles in a second on CPU, which makes it the env of the learning tests.
    """

    observation_size = 3
    action_size = 1
    max_torque, max_speed, dt, g = 2.0, 8.0, 0.05, 10.0

    def reset(self, key: jax.Array) -> _SimpleState:
        k_th, k_vel = jax.random.split(key)
        th = jax.random.uniform(k_th, (), minval=-jnp.pi, maxval=jnp.pi)
        vel = jax.random.uniform(k_vel, (), minval=-1.0, maxval=1.0)
        q = jnp.stack([th, vel])
        return _SimpleState(q, self._obs(q), jnp.zeros(()), jnp.zeros(()))

    def step(self, state: _SimpleState, action: jax.Array) -> _SimpleState:
        th, vel = state.pipeline_state
        u = self.max_torque * jnp.clip(action[0], -1.0, 1.0)
        angle = (th + jnp.pi) % (2 * jnp.pi) - jnp.pi
        reward = -(angle**2 + 0.1 * vel**2 + 0.001 * u**2)
        vel = jnp.clip(vel + (3 * self.g / 2 * jnp.sin(th) + 3.0 * u) * self.dt, -self.max_speed, self.max_speed)
        q = jnp.stack([th + vel * self.dt, vel])
        return state.replace(pipeline_state=q, obs=self._obs(q), reward=reward, done=jnp.zeros(()))

    @staticmethod
    def _obs(q: jax.Array) -> jax.Array:
        return jnp.stack([jnp.cos(q[0]), jnp.sin(q[0]), q[1]])


# --------------------------------------------------------------------------- registry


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


def __getattr__(name: str):
    """``ENV_NAMES`` and ``MJX_ENV_NAMES``: the registered tasks and the MJX ones among them, read at
    each access (also after a ``register_env`` from outside)."""
    if name == "ENV_NAMES":
        return env_names()
    if name == "MJX_ENV_NAMES":
        return mjx_env_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


# --------------------------------------------------------------------------- vectorised stepping


@struct.dataclass
class EnvState:
    """One env's carried state: the simulator state, its time in the episode and a reset key."""

    sim: Any
    time: jax.Array
    episode_return: jax.Array
    key: jax.Array


@struct.dataclass
class PooledEnvState(EnvState):
    """An ``EnvState`` with its env's start pool (``VectorEnv(start_pool=M)``): M initial simulator
    states. A subclass, not a field of ``EnvState``, so that a state without a pool has ``EnvState``'s
    own tree, the one a checkpoint of a run without ``start_pool`` holds."""

    starts: Any


@struct.dataclass
class StepInfo:
    """Per-env flags of one step: which episodes ended and how (and their undiscounted return)."""

    terminal: jax.Array
    truncated: jax.Array
    episode_return: jax.Array


def strongly_typed(tree):
    """The same tree with every leaf strongly typed: a weakly typed leaf (one made from a Python
    scalar) in a scan's carry or a jitted program's state makes its next call retrace."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


def _cast_like(tree, reference):
    return jax.tree.map(lambda x, ref: jnp.asarray(x, dtype=ref.dtype), tree, reference)


def _vmap_n(fn: Callable, n: int) -> Callable:
    for _ in range(n):
        fn = jax.vmap(fn)
    return fn


def select_envs(mask: jax.Array, on_true, on_false):
    """Leafwise ``where`` with a mask over the leading batch axes: ``on_true`` where ``mask``, else ``on_false``."""
    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim))
        return jnp.where(m, a, b)
    return jax.tree.map(pick, on_true, on_false)


class VectorEnv:
    """A batch of independent copies of one task with auto-reset (see the module docstring)."""

    def __init__(self, env: Any, episode_length: int, name: str = "", start_pool: int = 0):
        if start_pool < 0:
            raise ValueError(f"start_pool: must be >= 0 (0 = a fresh reset per episode), got {start_pool}")
        self.env = env
        self.name = name
        self.episode_length = int(episode_length)
        self.start_pool = int(start_pool)
        self.action_size = int(env.action_size)
        self._batched = {}  # (function, batch rank) -> that function vmapped and jitted

    @functools.cached_property
    def obs_size(self) -> int:
        """The observation's length, from the shape of one env's reset (``jax.eval_shape``: traced
        once, for it alone, on first use; ~3 s of host time for MJX's humanoid on a CPU). A
        ``Trainer`` reads its own off its state's shapes (``Trainer.obs_size``) and so adds no such
        trace. Brax's own ``observation_size`` runs a reset eagerly, op by op (about a minute for an
        MJX task on a CPU)."""
        return int(jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs.shape[-1])

    def _batched_fn(self, fn: Callable, batch_ndim: int) -> Callable:
        """``fn`` (one env's reset or step) vmapped over ``batch_ndim`` leading axes, jitted.

        One jitted function per batch rank, so that each program that resets or steps a batch of
        one shape (init, the epoch's auto-reset, a cohort's programs) reuses one trace of MJX's
        reset or step instead of tracing and batching it anew (~4 s of host time each for humanoid
        on a CPU: ``benchmarks/bench_train.py --parts trace``). Inside a jitted program it is an
        inlined call. The task is read when first traced: change ``env.sys`` only before that."""
        if (fn, batch_ndim) not in self._batched:
            self._batched[fn, batch_ndim] = jax.jit(_vmap_n(fn, batch_ndim))
        return self._batched[fn, batch_ndim]

    def _reset_one(self, key: jax.Array) -> EnvState:
        k_reset, k_carry = jax.random.split(key)
        sim = strongly_typed(self.env.reset(k_reset))
        return EnvState(sim, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32), k_carry)

    def reset(self, keys: jax.Array, pool: bool = True) -> EnvState:
        """Fresh episodes, one per key; ``keys`` has shape [*batch, 2]. With a start pool (and
        ``pool``), each env also draws its ``start_pool`` initial states, the first of which it
        starts from (``auto_reset``); ``pool=False`` (evaluation, which never auto-resets) skips them."""
        batch_ndim = keys.ndim - 1
        if not (pool and self.start_pool):
            state = self._batched_fn(self._reset_one, batch_ndim)(keys)
        else:
            split = _vmap_n(jax.random.split, batch_ndim)(keys)  # [*batch, 2, 2]
            k_pool, k_carry = split[..., 0, :], split[..., 1, :]
            pool_keys = _vmap_n(lambda k: jax.random.split(k, self.start_pool), batch_ndim)(k_pool)
            # the pool folded into the last batch axis: MJX's reset batched at the batch's own rank
            # (each rank of vmap batches its trace once more: ~3 s of host time for humanoid on a CPU)
            flat = pool_keys.reshape(*keys.shape[:-2], -1, 2) if batch_ndim else pool_keys
            starts = self._batched_fn(self._reset_one, flat.ndim - 1)(flat).sim
            starts = jax.tree.map(lambda x: x.reshape(*keys.shape[:-1], self.start_pool, *x.shape[flat.ndim - 1:]),
                                  starts)
            first = jax.tree.map(lambda x: x[(slice(None),) * batch_ndim + (0,)], starts)
            state = PooledEnvState(first, jnp.zeros(keys.shape[:-1], jnp.int32),
                                   jnp.zeros(keys.shape[:-1], jnp.float32), k_carry, starts)
        return state

    def step(self, state: EnvState, action: jax.Array, auto_reset: bool = True
             ) -> tuple[EnvState, Transition, StepInfo]:
        """Step every env; returns (next state, transition, info).

        With ``auto_reset`` the finished envs start a new episode; without it they are left
        as they ended (evaluation masks them out and so compiles no reset).
        """
        batch_ndim = action.ndim - 1
        sim = self._batched_fn(self.env.step, batch_ndim)(state.sim, action)
        sim = _cast_like(sim, state.sim)
        time = state.time + 1
        terminal = sim.done > 0.5
        truncated = jnp.logical_and(time >= self.episode_length, jnp.logical_not(terminal))
        done = jnp.logical_or(terminal, truncated)
        episode_return = state.episode_return + sim.reward.astype(jnp.float32)
        transition = Transition(
            obs=state.sim.obs,
            action=action,
            reward=sim.reward.astype(jnp.float32),
            next_obs=sim.obs,  # the real successor, also when the episode ends here
            terminal=terminal.astype(jnp.float32),
            truncated=truncated.astype(jnp.float32),
        )
        info = StepInfo(terminal=terminal, truncated=truncated, episode_return=episode_return)
        stepped = state.replace(sim=sim, time=time, episode_return=episode_return)  # the pool, if any, kept
        if not auto_reset:
            return stepped, transition, info
        return self.auto_reset(done, stepped, state.key), transition, info

    def auto_reset(self, done: jax.Array, stepped: EnvState, keys: jax.Array) -> EnvState:
        """``stepped`` with its ``done`` envs replaced by fresh episodes from ``keys``.

        A ``cond`` on whether any env is done, so that the steps where none is skip the reset's
        work (on a GPU the host reads the predicate: ``benchmarks/bench_train.py --parts conds``
        times this against resetting on every step). With a start pool the new episode starts
        from one of the env's pooled initial states, picked uniformly (``restart``), and the
        task's reset is not part of the program at all.
        """
        def fresh():
            if not isinstance(stepped, PooledEnvState):
                return select_envs(done, self.reset(keys), stepped)
            episodes = EnvState(stepped.sim, stepped.time, stepped.episode_return, stepped.key)
            new = select_envs(done, self.restart(stepped), episodes)  # the pool itself is never selected over
            return PooledEnvState(new.sim, new.time, new.episode_return, new.key, stepped.starts)

        return jax.lax.cond(jnp.any(done), fresh, lambda: stepped)

    def restart(self, state: PooledEnvState) -> EnvState:
        """New episodes from the start pool: each env's ``sim`` one of its ``starts``, picked
        uniformly with its carried key; time and return zero. Returned without the pool."""
        batch_ndim = state.time.ndim

        def one(starts, key):
            k_pick, k_carry = jax.random.split(key)
            i = jax.random.randint(k_pick, (), 0, self.start_pool)
            return EnvState(jax.tree.map(lambda x: x[i], starts), jnp.zeros((), jnp.int32),
                            jnp.zeros((), jnp.float32), k_carry)

        return _vmap_n(one, batch_ndim)(state.starts, state.key)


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
    if ls_iterations and name in _REGISTRY and not _REGISTRY.get(name).mjx:
        return (f"ls_iterations: {name} has no MuJoCo solver; allowed only for "
                f"{', '.join(mjx_env_names())} (0 keeps the task's own)")
    return None


def physics_error(name: str, physics: str) -> str | None:
    """Why the task ``name`` cannot run on ``physics`` (a one-line message), or None."""
    if physics not in PHYSICS:
        return f"physics: must be one of {', '.join(PHYSICS)}; got {physics!r}"
    if physics == "warp" and name in _REGISTRY and not _REGISTRY.get(name).mjx:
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
