"""The physics of the MJX tasks: MJX's JAX implementation (Brax's own pipeline, the default) or its
Warp implementation (``physics=warp``), behind Brax's pipeline interface.

``WarpPipeline`` has the ``init`` and ``step`` of ``brax.mjx.pipeline`` and takes its place in a
Brax env (``use_physics``), so the task's reset, observation and reward code run unchanged on
the state it returns: a ``brax.mjx.base.State`` whose ``q``, ``qd``, ``x`` and ``xd`` are
computed as Brax's pipeline computes them, from MJX's Warp ``Data``.

MuJoCo Warp keeps the contacts of all the worlds it steps in one buffer of ``naconmax`` rows,
filled in any order, so a contact row belongs to no single env. The carried state therefore
holds no contacts (its contact rows have length 0 and its Brax ``contact`` is None: no task's
observation or reward reads them; Brax's ant refuses ``use_contact_forces``): each step gives
the batch a fresh buffer of ``contacts_per_world`` rows per env. The number of envs a step
covers is known only under ``vmap``, so the step is a ``custom_vmap`` whose rule folds each
mapped axis into an explicit world axis (``_worlds``); all the envs of a batch, over every
vmapped axis (e.g. seeds and envs), are stepped by one call of MuJoCo Warp.

Warp compiles its kernels for an NVIDIA GPU, or for the CPU where there is none (about a minute
per task the first time, then cached in ``~/.cache/warp``); the CPU runs it, slowly.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib.util
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from apaa_jax.core.private_apis import WARP_IMPL_FIELD, mjx_normalize, set_brax_pipeline, warp_impl, with_warp_impl

__all__ = ["PHYSICS", "WarpPipeline", "warp_missing", "use_physics"]

PHYSICS = ("jax", "warp")
INSTALL_WARP = 'pip install -e ".[warp]"'


def warp_missing() -> str | None:
    """Why MJX's Warp implementation cannot run here (a one-line message), or None."""
    if importlib.util.find_spec("warp") is None:
        return f"physics: warp needs NVIDIA's warp-lang, which is not installed: {INSTALL_WARP}"
    from mujoco import mjx  # noqa: F401  (imports MJX's Warp bridge, which records whether warp imports)
    from mujoco.mjx import warp as mjx_warp
    if not mjx_warp.WARP_INSTALLED:
        return f"physics: warp-lang is installed but does not import; reinstall it: {INSTALL_WARP}"
    return None


def use_physics(env: Any, physics: str) -> None:
    """Run the Brax MJX env ``env`` on ``physics`` (one of ``PHYSICS``, as ``apaa_jax.envs.physics_error``
    allows it): ``warp`` puts a ``WarpPipeline`` in place of its pipeline; ``jax`` leaves Brax's own."""
    if physics == "warp":
        set_brax_pipeline(env, WarpPipeline())


def _option_key(sys) -> tuple:
    """The solver options of ``sys`` as hashable Python values (the cache key of its Warp model)."""
    return tuple((f.name, np.asarray(getattr(sys.opt, f.name)).tobytes())
                 for f in dataclasses.fields(sys.opt) if f.name != WARP_IMPL_FIELD)


def _mj_model(sys):
    """``sys.mj_model`` with the options of ``sys`` (Brax sets ant's and humanoid's solver on
    ``sys.opt``, ``set_ls_iterations`` its line search; the MjModel keeps the XML's)."""
    mj = copy.copy(sys.mj_model)
    for f in dataclasses.fields(sys.opt):
        if f.name == WARP_IMPL_FIELD or not hasattr(mj.opt, f.name):
            continue
        value = np.asarray(getattr(sys.opt, f.name))
        if value.ndim:
            getattr(mj.opt, f.name)[:] = value
        else:
            setattr(mj.opt, f.name, value.item())
    return mj


def _normalized_quaternions(mj, qpos: jax.Array) -> jax.Array:
    """``qpos`` with the quaternion of each free and ball joint of ``mj`` normalised, as MJX's JAX
    kinematics stores it (``private_apis.mjx_normalize``)."""
    from mujoco import mjtJoint
    for kind, adr in zip(mj.jnt_type, mj.jnt_qposadr):
        start = adr + 3 if kind == mjtJoint.mjJNT_FREE else adr if kind == mjtJoint.mjJNT_BALL else None
        if start is not None:
            qpos = qpos.at[start:start + 4].set(mjx_normalize(qpos[start:start + 4]))
    return qpos


def _quiet_solver_limits(m):
    """``m`` without MuJoCo Warp's printed warning when a step's solver or line search reaches its
    iteration limit: Brax's ant and humanoid solve with one iteration of four line-search steps, so
    every step reaches it (its other overflow warnings, e.g. of contacts, are kept)."""
    from mujoco.mjx import warp as mjx_warp
    limits = mjx_warp.mjwp_types.OverflowType.ITERATIONS | mjx_warp.mjwp_types.OverflowType.LS_ITERATIONS
    opt = warp_impl(m.opt)
    return m.replace(opt=with_warp_impl(m.opt, opt.replace(warn_overflow=int(opt.warn_overflow) & ~int(limits))))


class WarpPipeline:
    """Brax's MJX pipeline (``init``, ``step``) on MJX's Warp implementation (module docstring).

    ``init``/``step`` take Brax's ``System`` as ``brax.mjx.pipeline`` does; the Warp model is built
    from its ``mj_model`` with its solver options, once per distinct options."""

    def __init__(self, contacts_per_world: int = 0):
        import warp
        warp.config.log_level = warp.LOG_WARNING  # else a line per kernel module it loads (hundreds per task)
        self.contacts_per_world = contacts_per_world  # 0 = MuJoCo Warp's own guess for the model
        self._models = {}  # _option_key(sys) -> (mjx Model, one world's Data)
        self._worlds_fns = {}  # (function, option key, worlds) -> its custom_vmap

    # ------------------------------------------------------------------ the model and its data

    def model(self, sys):
        """(the Warp ``mjx.Model`` of ``sys``, one world's initial ``mjx.Data``, whose contact buffer
        ``_full`` tiles for each call)."""
        key = _option_key(sys)
        if key not in self._models:
            from mujoco import mjx
            mj = _mj_model(sys)
            with jax.ensure_compile_time_eval():  # concrete arrays, also when first called inside a trace
                m = _quiet_solver_limits(mjx.put_model(mj, impl="warp"))
                d = mjx.make_data(mj, impl="warp", naconmax=self.contacts_per_world or None)
            self._models[key] = (m, d)
        return self._models[key]

    # ------------------------------------------------------------------ brax's pipeline interface

    def init(self, sys, q, qd, act=None, ctrl=None, unused_debug: bool = False):
        """The state at ``q``, ``qd`` (and ``act``, ``ctrl``), as ``brax.mjx.pipeline.init``."""
        _, data = self.model(sys)
        data = _carried(data).replace(qpos=q, qvel=qd)
        if act is not None:
            data = data.replace(act=act)
        if ctrl is not None:
            data = data.replace(ctrl=ctrl)
        # MJX's JAX kinematics writes the free and ball joints' quaternions back normalised, and the
        # task observes qpos; MuJoCo Warp leaves qpos as given
        data = self._call("forward", sys, data)
        return _brax_state(sys, data.replace(qpos=_normalized_quaternions(sys.mj_model, data.qpos)))

    def step(self, sys, state, act, unused_debug: bool = False):
        """One physics step with controls ``act``, as ``brax.mjx.pipeline.step``."""
        data = _mjx_data(state).replace(ctrl=act)
        return _brax_state(sys, self._call("step", sys, data))

    # ------------------------------------------------------------------ batching over worlds

    def _call(self, name: str, sys, data):
        """MJX's ``name`` (forward or step) of one world's ``data`` (its contacts stripped)."""
        return self._worlds(name, sys, 0)(data)

    def _worlds(self, name: str, sys, worlds: int) -> Callable:
        """MJX's ``name`` on a Data with an explicit leading axis of ``worlds`` worlds (0 = one world,
        no axis), as a ``custom_vmap``: vmapped over n, it runs on n·worlds worlds (the module docstring)."""
        key = (name, _option_key(sys), worlds)
        if key in self._worlds_fns:
            return self._worlds_fns[key]
        m, template = self.model(sys)

        @jax.custom_batching.custom_vmap
        def run(data):
            from mujoco import mjx
            n = max(worlds, 1)
            explicit = data if worlds else jax.tree.map(lambda x: x[None], data)
            out = _carried(jax.vmap(functools.partial(getattr(mjx, name), m))(_full(explicit, template, n)))
            return out if worlds else jax.tree.map(lambda x: x[0], out)

        @run.def_vmap
        def rule(axis_size, in_batched, data):
            data = jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + x.shape),
                                data, in_batched[0])
            n = max(worlds, 1)
            flat = jax.tree.map(lambda x: x.reshape((axis_size * n,) + x.shape[1 + bool(worlds):]), data)
            out = self._worlds(name, sys, axis_size * n)(flat)
            out = jax.tree.map(lambda x: x.reshape((axis_size,) + ((n,) if worlds else ()) + x.shape[1:]), out)
            return out, jax.tree.map(lambda _: True, out)

        self._worlds_fns[key] = run
        return run


# --------------------------------------------------------------------------- Data without contacts


def _shared_fields() -> frozenset[str]:
    """The fields of MJX's Warp data shared by all the worlds of a call: the contact buffer, its
    counters and its sizes."""
    from mujoco.mjx.warp.types import DATA_NON_VMAP
    return frozenset(DATA_NON_VMAP)


def _carried(data):
    """``data`` as the state carries it: its Warp fields (``private_apis.warp_impl``) a dict of the
    per-world ones only.

    A plain dict, not MJX's ``DataWarp``: ``vmap`` maps a ``DataWarp`` by rules of its own (its shared
    fields unmapped), where every other transform of the carried state maps all of its leaves."""
    shared = _shared_fields()
    impl = warp_impl(data)
    per_world = {f.name: getattr(impl, f.name) for f in dataclasses.fields(impl) if f.name not in shared}
    return with_warp_impl(data, per_world)


def _full(data, template, worlds: int):
    """The carried ``data`` of ``worlds`` worlds (an explicit leading axis) as MJX's Warp data, with a
    fresh contact buffer: the one-world ``template``'s, tiled ``worlds`` times."""
    template_impl = warp_impl(template)
    per_world = template_impl.naconmax

    def tiled(name, x):  # the contact rows (of length 0 where unused) tiled; the counters as they are
        return jnp.tile(x, (worlds,) + (1,) * (x.ndim - 1)) if name.startswith("contact__") else jnp.asarray(x)

    shared = {name: tiled(name, getattr(template_impl, name)) for name in _shared_fields()
              if isinstance(getattr(template_impl, name), (jax.Array, np.ndarray))}
    impl = template_impl.replace(**warp_impl(data), **shared, naconmax=per_world * worlds,
                                 naccdmax=template_impl.naccdmax * worlds, nworld=worlds)
    return with_warp_impl(data, impl)


# --------------------------------------------------------------------------- brax's state


def _mjx_data(state):
    """The ``mjx.Data`` fields of a ``brax.mjx.base.State``."""
    from mujoco import mjx
    return mjx.Data(**{f.name: getattr(state, f.name) for f in dataclasses.fields(mjx.Data)})


def _brax_state(sys, data):
    """``data`` as the ``brax.mjx.base.State`` Brax's MJX pipeline returns (``q``, ``qd``, ``x``, ``xd``
    computed as it does), with no contacts (module docstring)."""
    from brax.base import Motion, Transform
    from brax.mjx.base import State
    x = Transform(pos=data.xpos[1:], rot=data.xquat[1:])
    cvel = Motion(vel=data.cvel[1:, 3:], ang=data.cvel[1:, :3])
    offset = Transform.create(pos=data.xpos[1:, :] - data.subtree_com[sys.body_rootid[1:]])
    xd = offset.vmap().do(cvel)
    fields = {f.name: getattr(data, f.name) for f in dataclasses.fields(data)}
    return State(q=data.qpos, qd=data.qvel, x=x, xd=xd, contact=None, **fields)
