"""apaa_jax: APAA and its baselines as a vectorised, on-device JAX trainer.

The package's folders are its layers, each importing only those below it:

* ``core``: array types, the losses of the paper's equations, networks, observation normalisation, the
  replay buffer and the reservoir (pure, traced); the exceptions; every use of a library's private API.
* ``agents``: the learners, their configs and the algorithm registry (``agents.register``).
* ``envs``: the tasks, their registry (``envs.register_env``) and the MJX physics adapter.
* ``config``: the run's typed settings, presets, building and validating a config, the strict CLI.
* ``training``: the device program: one run's jitted builders, cohorts, value-bias statistics, memory.
* ``runs``: a run on disk and in a process: the loop's one pass, run directory, checkpoints, resume, logs.
* ``analysis``: results of runs read into curves, statistics, figures, reports, the answer's protocol.
* ``studies``: what the commands of ``experiments/`` and ``benchmarks/`` run: the grid, the answer's
  steps, config variants, time to a return, the benchmarks' loop variants.

The commands are ``python -m apaa_jax.train``, ``apaa_jax.evaluate`` and ``apaa_jax.render``. Here:
``train``, ``load_policy``, the registries and config types, and ``stats``, ``results`` and ``plots``
(imported when first used).
"""


def _quiet_third_party() -> None:
    """Silence, by their exact text, the messages brax and mujoco-mjx print at import and env build that a
    user can do nothing about.

    * Brax's ``UserWarning`` "Brax System, piplines and environments are not actively being
      maintained. ..." (``warnings.warn`` in ``brax/io/mjcf.py``'s ``load_model``, brax 0.14, on
      every MJX env built): a warnings filter on that message.
    * ``Failed to import warp: No module named 'warp'`` and ``Failed to import mujoco_warp: No module
      named 'warp'``: bare ``print()`` calls to stdout in ``mujoco/mjx/warp/__init__.py``
      (mujoco-mjx 4.1) when the optional NVIDIA Warp backend is not installed; ``import brax``
      and ``import mujoco.mjx`` run it. No filter reaches a print, so an import hook runs that one
      module with stdout captured and writes back every captured line but those two (a Warp
      that is installed and fails prints another reason, which is kept).

    Installed once, when ``apaa_jax`` is imported, before anything imports brax or MuJoCo's MJX
    (it imports neither)."""
    import re
    import sys
    import warnings

    warnings.filterwarnings("ignore", message=r"Brax System, piplines and environments are not actively being "
                            r"maintained", category=UserWarning)

    module = "mujoco.mjx.warp"
    if module in sys.modules or any(isinstance(f, _QuietImport) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _QuietImport(module, re.compile(r"Failed to import (warp|mujoco_warp): "
                                                            r"No module named 'warp'")))


class _QuietImport:
    """A meta path finder for one module: it is executed with stdout captured, and the captured lines
    that ``drop`` matches in full are left out of what is then written back."""

    def __init__(self, name: str, drop):
        self.name, self.drop = name, drop

    def find_spec(self, name, path, target=None):
        if name != self.name:
            return None
        import importlib.machinery

        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _QuietLoader(spec.loader, self.drop)
        return spec


class _QuietLoader:
    def __init__(self, inner, drop):
        self.inner, self.drop = inner, drop

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module) -> None:
        import contextlib
        import io
        import sys

        captured = io.StringIO()
        try:
            with contextlib.redirect_stdout(captured):
                self.inner.exec_module(module)
        finally:
            kept = [line for line in captured.getvalue().splitlines(keepends=True)
                    if not self.drop.fullmatch(line.rstrip("\n"))]
            if kept:
                sys.stdout.write("".join(kept))

    def __getattr__(self, name):  # get_code, get_source, is_package, ... of the wrapped loader
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)


_quiet_third_party()

from apaa_jax import agents, envs
from apaa_jax.core import losses, networks
from apaa_jax.agents import AgentState, get_agent
from apaa_jax.config import LearnerConfig, TrainConfig, build_config
from apaa_jax.envs import make_env
from apaa_jax.core.errors import ConfigError
from apaa_jax.core.types import Transition

__all__ = [
    "losses",
    "networks",
    "ALGORITHMS",
    "AgentState",
    "get_agent",
    "LearnerConfig",
    "TrainConfig",
    "ConfigError",
    "build_config",
    "ENV_NAMES",
    "make_env",
    "Transition",
    "train",
    "load_policy",
]


_ANALYSIS = {"stats": "apaa_jax.analysis.stats", "results": "apaa_jax.analysis.results",
             "plots": "apaa_jax.analysis.plots"}


def __getattr__(name: str):
    """``ALGORITHMS`` and ``ENV_NAMES``: the registered algorithms and tasks, read at each access (also after
    a ``register`` or ``register_env`` from outside the package); ``stats``, ``results`` and ``plots``
    (``from apaa_jax import stats``), imported when first used: plots needs matplotlib, which training does not."""
    if name == "ALGORITHMS":
        return agents.ALGORITHMS
    if name == "ENV_NAMES":
        return envs.ENV_NAMES
    if name in _ANALYSIS:
        import importlib

        return importlib.import_module(_ANALYSIS[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def train(cfg, **kwargs):
    """Train a config end to end (see ``apaa_jax.runs.loop.train``)."""
    from apaa_jax.runs.loop import train as _train

    return _train(cfg, **kwargs)


def load_policy(path, seed: int = 0):
    """A jitted ``act(obs) -> action`` of a saved run's policy mean (see ``apaa_jax.evaluate.load_policy``)."""
    from apaa_jax.evaluate import load_policy as _load_policy

    return _load_policy(path, seed)

