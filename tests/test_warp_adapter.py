"""``physics=warp``'s adapter (``apaa_jax.envs.physics``) on any CPU, with a fake of the Warp side in place of warp-lang.

tests/test_physics.py runs MuJoCo Warp itself and skips where warp-lang is not installed (CI: a 150 MB
wheel and minutes of kernel compiles). Here a fake stands in for exactly what the adapter calls of it:
the ``warp`` module (its log level), ``mjx.put_model``/``make_data`` with ``impl="warp"`` (a model and
data of MJX's Warp layout: a contact buffer and counters shared by all the worlds of a call, the other
fields per world, mapped by ``vmap`` as MJX maps the real ones) and ``mjx.forward``/``step`` on such data,
which record what each call was given and then compute one world with MJX's JAX implementation. So
everything of the adapter's own runs for real: the model built once per solver options, with the
options of the Brax system; the solver-limit warnings cleared; the contacts stripped from the carried
state and a fresh buffer tiled for each call; the vmapped axes (seeds and envs) folded into one call
of all their worlds; the quaternions normalised; and the state converted back to Brax's. A small MJX task
rolled out on the fake from the same resets with the same actions matches MJX's JAX pipeline.

The real thing, on a machine with an NVIDIA GPU (or slowly on a CPU, a minute per task to compile the
kernels the first time)::

    pip install -e ".[warp]"
    python -m pytest -q tests/test_physics.py    # MuJoCo Warp against MJX's JAX implementation, and a run
"""

import collections
import dataclasses
import enum
import importlib.machinery
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.interpreters import batching
from mujoco import mjx
from mujoco.mjx import warp as mjx_warp
from mujoco.mjx._src import dataclasses as mjx_dataclasses
from mujoco.mjx._src import types as mjx_types
from mujoco.mjx.warp import types as warp_types

from apaa_jax.envs import physics
from apaa_jax.envs import VectorEnv, make_env
from apaa_jax.core.private_apis import brax_n_frames, brax_pipeline, warp_impl
from apaa_jax.core.testing import random_rollout

SEEDS, ENVS, STEPS, EPISODE = 2, 2, 8, 4
CONTACTS_PER_WORLD = 6  # the fake's "own guess for the model" of MuJoCo Warp's contact rows per world


class Overflow(enum.IntFlag):  # MuJoCo Warp's OverflowType, as the adapter reads it
    NEFC = 1
    BROADPHASE = 2
    NARROWPHASE = 4
    ITERATIONS = 8
    LS_ITERATIONS = 16


# The fake's Data fields: MJX's shared ones (DATA_NON_VMAP, typed as the real DataWarp types them: an array
# is a pytree leaf, an int static) and, per world, one world's JAX data and its overflow flags.
_SHARED_TYPES = {f.name: f.type for f in dataclasses.fields(warp_types.DataWarp) if f.name in warp_types.DATA_NON_VMAP}
def _pytree_node(name: str, fields: dict):
    """A class of MJX's ``PyTreeNode`` kind (a frozen dataclass whose jax.Array fields are its leaves) with ``fields``."""
    return types.new_class(name, (mjx_dataclasses.PyTreeNode,), exec_body=lambda ns: ns.update(__annotations__=fields))


FakeDataWarp = _pytree_node("FakeDataWarp", dict(jax_impl=mjx_types.DataJAX, overflow=jax.Array, **_SHARED_TYPES))
FakeOptionWarp = _pytree_node("FakeOptionWarp", dict(warn_overflow=int, jax_impl=mjx_types.OptionJAX))


def _per_world(d, map_leaf):
    """``d`` with ``map_leaf`` applied to every leaf of its per-world fields, its shared fields as they are."""
    return FakeDataWarp(**{f.name: getattr(d, f.name) if f.name in warp_types.DATA_NON_VMAP
                           else jax.tree.map(map_leaf, getattr(d, f.name)) for f in dataclasses.fields(FakeDataWarp)})


def _to_elt(cont, _, d, axis):  # vmap maps the per-world fields only, as MJX's rule for DataWarp does
    return _per_world(d, lambda x: cont(x, axis))


def _from_elt(cont, axis_size, d, axis_dest):
    return _per_world(d, lambda x: cont(axis_size, x, axis_dest))


batching.register_vmappable(FakeDataWarp, int, int, _to_elt, _from_elt, None)


class FakeWarp:
    """The Warp side, recording: ``models`` (the options of each MjModel put), ``calls`` (per call of forward or
    step as the device runs it: its name, ``nworld``, the shared contact buffer's rows and ``naconmax``, the
    model's ``warn_overflow``)."""

    def __init__(self):
        self.models, self.calls = [], []
        self.real = dict(put_model=mjx.put_model, make_data=mjx.make_data, forward=mjx.forward, step=mjx.step)

    def put_model(self, mj, *args, impl=None, **kwargs):
        m = self.real["put_model"](mj, *args, **kwargs)
        if impl != "warp":
            return m
        self.models.append(dict(iterations=mj.opt.iterations, ls_iterations=mj.opt.ls_iterations))
        return m.replace(opt=m.opt.replace(_impl=FakeOptionWarp(warn_overflow=int(~0 & 0xFF), jax_impl=m.opt._impl)))

    def make_data(self, mj, *args, impl=None, naconmax=None, **kwargs):
        d = self.real["make_data"](mj, *args, **kwargs)
        if impl != "warp":
            return d
        rows = naconmax or CONTACTS_PER_WORLD
        shared = {name: (jnp.zeros((rows, 3)) if name.startswith("contact__") else jnp.zeros((1,), jnp.int32))
                  if kind is jax.Array else (rows if name == "naconmax" else 1) for name, kind in _SHARED_TYPES.items()}
        return d.replace(_impl=FakeDataWarp(jax_impl=d._impl, overflow=jnp.zeros((), jnp.int32), **shared))

    def function(self, name):
        real = self.real[name]

        def call(m, d):
            if not isinstance(d._impl, FakeDataWarp):
                return real(m, d)  # Brax's own pipeline (the JAX implementation) calls it too
            impl = d._impl
            call = (name, impl.nworld, impl.contact__pos.shape[0], impl.naconmax, m.opt._impl.warn_overflow)
            jax.debug.callback(lambda: self.calls.append(call))  # when it runs (traces of a vmap rule's own do not)
            one_world = real(m.replace(opt=m.opt.replace(_impl=m.opt._impl.jax_impl)), d.replace(_impl=impl.jax_impl))
            return one_world.replace(_impl=impl.replace(jax_impl=one_world._impl))
        return call


@pytest.fixture
def fake_warp(monkeypatch):
    fake = FakeWarp()
    module = types.ModuleType("warp")
    module.__spec__ = importlib.machinery.ModuleSpec("warp", None)  # found by importlib.util.find_spec
    module.config, module.LOG_WARNING = types.SimpleNamespace(log_level=None), 30
    monkeypatch.setitem(__import__("sys").modules, "warp", module)
    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", True)
    monkeypatch.setattr(mjx_warp, "mjwp_types", types.SimpleNamespace(OverflowType=Overflow))
    for name in ("put_model", "make_data"):
        monkeypatch.setattr(mjx, name, getattr(fake, name))
    for name in ("forward", "step"):
        monkeypatch.setattr(mjx, name, fake.function(name))
    fake.module = module
    return fake


# A box on a free joint (its quaternion drawn off the unit sphere by the reset, as MJX's kinematics then
# normalises it) and a motorised hinge, without contacts: MJX's smallest programs, so both rollouts compile in
# seconds (the adapter's contact buffer is the fake's either way).
TINY_XML = """<mujoco><option timestep="0.01"/><default><geom contype="0" conaffinity="0"/></default><worldbody>
  <body pos="0 0 0.3"><freejoint/><geom type="box" size="0.1 0.1 0.1"/></body>
  <body pos="1 0 0.5"><joint name="hinge" type="hinge" axis="0 1 0"/>
    <geom type="capsule" size="0.05" fromto="0 0 0 0.3 0 0"/></body>
</worldbody><actuator><motor joint="hinge" gear="1"/></actuator></mujoco>"""


def tiny_task(physics_name: str) -> VectorEnv:
    from brax.envs.base import PipelineEnv, State
    from brax.io import mjcf

    class Tiny(PipelineEnv):
        def __init__(self):
            super().__init__(mjcf.loads(TINY_XML), backend="mjx", n_frames=2)

        def reset(self, rng):
            q = self.sys.init_q + jax.random.uniform(rng, (self.sys.q_size(),), minval=-0.1, maxval=0.1)
            state = self.pipeline_init(q, jnp.zeros(self.sys.qd_size()))
            return State(state, jnp.concatenate([state.q, state.qd]), jnp.zeros(()), jnp.zeros(()), {})

        def step(self, state, action):
            pipeline_state = self.pipeline_step(state.pipeline_state, action)
            return state.replace(pipeline_state=pipeline_state, reward=-jnp.sum(pipeline_state.x.pos ** 2),
                                 obs=jnp.concatenate([pipeline_state.q, pipeline_state.qd]))

    task = Tiny()
    physics.use_physics(task, physics_name)
    return VectorEnv(task, episode_length=EPISODE)


def test_the_adapter_steps_as_mjxs_jax_pipeline_in_one_call_of_all_its_worlds(fake_warp):
    rollouts, envs = {}, {}
    for name in ("jax", "warp"):
        envs[name] = env = tiny_task(name)
        rollouts[name] = jax.device_get(random_rollout(env, (SEEDS, ENVS), STEPS, jax.random.PRNGKey(0)))
    assert isinstance(brax_pipeline(env.env), physics.WarpPipeline) and fake_warp.module.config.log_level == 30
    (reset_jax, ref, _), (reset_warp, got, final) = rollouts["jax"], rollouts["warp"]
    quaternions = np.linalg.norm(reset_warp[..., 3:7], axis=-1)
    np.testing.assert_allclose(quaternions, 1.0, rtol=1e-6)  # normalised, as MJX's JAX kinematics stores them
    np.testing.assert_allclose(reset_warp, reset_jax, atol=1e-6)
    np.testing.assert_allclose(got.next_obs, ref.next_obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got.reward, ref.reward, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(got.truncated, ref.truncated)
    assert got.truncated.sum() > 0  # episodes reached the time limit and restarted within the rollout

    worlds, sys_ = SEEDS * ENVS, env.env.sys
    assert fake_warp.models == [dict(iterations=sys_.opt.iterations, ls_iterations=sys_.opt.ls_iterations)]
    quiet = int(~0 & 0xFF) & ~int(Overflow.ITERATIONS | Overflow.LS_ITERATIONS)  # the solver's limits unwarned
    # one call of MuJoCo Warp per physics step (n_frames per env step) of all the envs of both vmapped axes,
    # and one forward per reset (the first, then each step where some episode ended), each with a fresh contact
    # buffer of the rows of all its worlds
    resets = 1 + int(np.sum(np.any((got.terminal + got.truncated) > 0, axis=(1, 2))))
    one_call = (worlds, CONTACTS_PER_WORLD * worlds, CONTACTS_PER_WORLD * worlds, quiet)
    assert collections.Counter(fake_warp.calls) == {("step", *one_call): STEPS * brax_n_frames(env.env),
                                                   ("forward", *one_call): resets}
    carried = final.sim.pipeline_state
    assert carried.contact is None and set(warp_impl(carried)) == {"jax_impl", "overflow"}  # no contact rows carried
    assert carried.q.shape[:2] == (SEEDS, ENVS)


def test_one_warp_model_per_distinct_solver_options_taking_the_systems_options(fake_warp):
    """A task made with ``physics=warp`` steps on the adapter, whose Warp model is built from the MjModel with
    the Brax system's options (which Brax and ``set_ls_iterations`` set on ``sys.opt``, not on the MjModel),
    once per distinct options."""
    assert physics.warp_missing() is None  # the fake passes for an installed warp-lang
    env = make_env("hopper", physics="warp", ls_iterations=3)
    pipeline, sys = brax_pipeline(env.env), env.env.sys
    assert isinstance(pipeline, physics.WarpPipeline)
    assert sys.mj_model.opt.ls_iterations != 3  # the XML's, which the Warp model must not take
    pipeline.model(sys)
    pipeline.model(sys)
    other = sys.tree_replace({"opt.iterations": 7})
    pipeline.model(other)
    assert fake_warp.models == [dict(iterations=sys.opt.iterations, ls_iterations=3), dict(iterations=7, ls_iterations=3)]
    assert len(pipeline._models) == 2


def test_free_and_ball_joint_quaternions_are_normalised_and_nothing_else():
    """What MJX's JAX kinematics writes back into qpos and MuJoCo Warp does not (``_normalized_quaternions``)."""
    import mujoco

    xml = """<mujoco><worldbody>
      <body><freejoint/><geom type="sphere" size="0.1"/>
        <body pos="0 0 1"><joint type="ball"/><geom type="sphere" size="0.1"/>
          <body pos="0 0 1"><joint type="hinge"/><geom type="sphere" size="0.1"/></body></body></body>
    </worldbody></mujoco>"""
    mj = mujoco.MjModel.from_xml_string(xml)
    qpos = jnp.array([1.0, 2.0, 3.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0, 4.0, 0.0, 5.0])  # free: xyz + quat, ball: quat, hinge
    got = np.asarray(physics._normalized_quaternions(mj, qpos))
    np.testing.assert_allclose(got, [1, 2, 3, 1, 0, 0, 0, 0, 0.6, 0.8, 0, 5], rtol=1e-6)
