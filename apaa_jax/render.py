"""Watch a saved policy: ``python -m apaa_jax.render run_dir=DIR out=policy.html`` (or ``out=policy.mp4``).

``rollout`` plays one episode of a run's newest checkpoint with the policy mean (the trainer's
own env, no auto-reset, stopped at the episode's end) and keeps its pipeline states;
``render_html`` writes them as Brax's interactive viewer (``brax.io.html``, a page that loads
three.js from a CDN) and ``render_mp4`` as a video drawn by MuJoCo's renderer from the same
model (``env.sys.mj_model``). ``render`` does all three from a run directory; the CLI and the
notebooks call these functions.

MP4 needs an OpenGL backend for MuJoCo, which MuJoCo picks from ``MUJOCO_GL`` when it is first
imported: ``choose_gl_backend`` (called by the CLI before anything imports MuJoCo) keeps a
value the user set and otherwise tries EGL (GPU machines, or Mesa's EGL) and then OSMesa (CPU;
``apt-get install libosmesa6``) in a subprocess and sets the first that renders. A failure to open
MuJoCo's renderer is a ``RenderError`` only where ``gl_unavailable`` confirms that this process's
backend cannot render a frame in a fresh process either; any other error is raised as it is. Only MJX
envs have a MuJoCo model; the pure-JAX ``pendulum`` is refused. A file is written only once it
is complete (into a temporary name beside it, then renamed).

Exit codes: 0 written, 2 bad arguments or an unusable run (one line naming the key),
3 the MP4 cannot be made on this machine (no working GL backend, or imageio missing).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from apaa_jax.runs import atomic_write
from apaa_jax.config.cli import arguments, asks_for_help, fail, int_argument
from apaa_jax.config import parse_overrides
from apaa_jax.core.errors import ConfigError, RenderError

__all__ = ["Rollout", "RenderError", "FORMATS", "GL_BACKENDS", "choose_gl_backend", "backend_in_use", "gl_unavailable",
           "check_gl", "rollout", "html", "render_html", "render_mp4", "render", "main"]

FORMATS = (".html", ".mp4")
# Tried in this order when MUJOCO_GL is unset: EGL renders headless on a GPU (or with Mesa's
# EGL on a CPU), OSMesa is Mesa's software renderer. GLFW, MuJoCo's own default, needs a display.
GL_BACKENDS = ("egl", "osmesa")
_GL_HINT = ("on a GPU machine use MUJOCO_GL=egl; on a CPU box install OSMesa (apt-get install libosmesa6) and "
            "use MUJOCO_GL=osmesa; or write out=FILE.html, which needs no GL")
# A one-sphere scene: rendering it tests a GL backend (in a subprocess, or in this process).
_PROBE_XML = '<mujoco><worldbody><geom type="sphere" size="1"/></worldbody></mujoco>'
_PROBE = f"""\
import mujoco
model = mujoco.MjModel.from_xml_string({_PROBE_XML!r})
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
renderer = mujoco.Renderer(model, 16, 16)
renderer.update_scene(data)
renderer.render()
renderer.close()
"""
_KEYS = ("run_dir", "out", "seed", "steps", "key", "width", "height")

USAGE = """usage: python -m apaa_jax.render run_dir=DIR out=FILE.html|FILE.mp4 [seed=0] [steps=0] [key=0]
                                [width=640] [height=480]

Play one episode of the policy mean of a run's newest checkpoint and write it as Brax's
interactive HTML viewer or as an MP4 drawn by MuJoCo's renderer (needs MUJOCO_GL=egl or osmesa;
chosen automatically when unset). seed: the run's seed index; steps: at most this many steps
(0 = the run's episode length); key: the PRNG seed of the initial state; width, height: MP4 pixels."""


@dataclasses.dataclass
class Rollout:
    """One episode of a saved policy.

    ``states`` are ``brax.base.State`` (``q``, ``qd``, ``x``, ``xd``) of one env, from the initial
    state on: one more than ``rewards``. ``terminated`` tells a true termination from an episode
    cut by the time limit or by ``steps``.
    """

    env: Any  # the Brax env: ``sys`` (with ``mj_model``) and ``dt``
    states: list[Any]
    rewards: np.ndarray
    terminated: bool

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.rewards))


# --------------------------------------------------------------------------- GL backend


def _probe(backend: str) -> str:
    """'' if MuJoCo renders a frame with ``MUJOCO_GL=backend`` (in a subprocess), else why not (one line)."""
    env = {**os.environ, "MUJOCO_GL": backend}
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "timed out"
    if proc.returncode == 0:
        return ""
    lines = [line.strip() for line in proc.stderr.splitlines() if line.strip()]
    return lines[-1] if lines else f"exit code {proc.returncode}"


def choose_gl_backend() -> str | None:
    """Set ``MUJOCO_GL`` for this process to a backend that renders here; returns it (None if none does).

    A value the user set is kept as it is. Otherwise each of ``GL_BACKENDS`` is tried in a
    subprocess. Call it before anything imports MuJoCo (brax does): MuJoCo reads ``MUJOCO_GL``
    once, at import, so afterwards this only reports.
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules:
        return None
    for backend in GL_BACKENDS:
        if not _probe(backend):
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


def backend_in_use() -> str | None:
    """The GL backend MuJoCo renders with in this process (``egl``, ``osmesa``, ``glfw``, ...), fixed when
    MuJoCo was imported; None if that backend's library could not even be imported. Imports MuJoCo."""
    import mujoco

    context = getattr(mujoco, "GLContext", None)
    module = getattr(context, "__module__", "") or ""
    if not module.startswith("mujoco.") or module.startswith("mujoco.rendering"):
        return None  # MuJoCo's placeholder, which raises ImportError: no backend library loaded
    return module.split(".")[1]


def gl_unavailable() -> str | None:
    """Why MuJoCo cannot render in this process (one line), or None if it can.

    The explicit check behind every RenderError about GL: the backend this process's MuJoCo uses
    (``backend_in_use``) renders a one-sphere scene in a fresh process, or it does not; a failure
    to render that is not this one is an error of its own, never "no GL backend"."""
    backend = backend_in_use()
    if backend is None:
        return f"MuJoCo could not import the library of its GL backend (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r})"
    reason = _probe(backend)
    return f"MUJOCO_GL={backend} cannot render here ({reason})" if reason else None


def _gl_failure(err: BaseException) -> RenderError:
    """A one-line RenderError naming the backend that failed and how to get one."""
    chosen = os.environ.get("MUJOCO_GL")
    backend = f"MUJOCO_GL={chosen}" if chosen else "its default backend (GLFW, which needs a display; MUJOCO_GL unset)"
    reason = (str(err).strip().splitlines() or [""])[-1]
    return RenderError(f"out: MP4 needs an OpenGL backend for MuJoCo and {backend} failed "
                       f"({type(err).__name__}: {reason}); {_GL_HINT}")


def _check_size(width: int, height: int) -> None:
    """ConfigError naming ``width`` or ``height`` if it is below one pixel."""
    for name, value in (("width", width), ("height", height)):
        if value < 1:
            raise ConfigError(f"{name}: must be at least 1 pixel; got {value}")


def check_gl() -> None:
    """Render one frame of a one-sphere scene with the GL backend MuJoCo uses in this process;
    RenderError naming the backend if it cannot (a second, so a CLI fails before loading a run)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(_PROBE_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with contextlib.closing(_open_renderer(model, 16, 16)) as renderer:
        renderer.update_scene(data)
        renderer.render()


def _open_renderer(model: Any, width: int, height: int) -> Any:
    """A ``mujoco.Renderer`` for ``model``; RenderError (naming the backend) if there is no GL context.

    MuJoCo and PyOpenGL report a missing GL backend with many types (FatalError, ImportError,
    AttributeError, RuntimeError), which a coding error raises too: a failure is a RenderError
    only once ``gl_unavailable`` confirms that the backend cannot render here; otherwise it is raised as is.
    """
    import mujoco

    _check_size(width, height)
    width = min(width, model.vis.global_.offwidth)
    height = min(height, model.vis.global_.offheight)
    try:
        with warnings.catch_warnings():  # GLFW warns before MuJoCo raises; the error says it all
            warnings.simplefilter("ignore")
            return mujoco.Renderer(model, height=height, width=width)
    except Exception as err:
        if gl_unavailable() is None:
            raise  # the backend renders: this is no missing GL, but an error of its own
        raise _gl_failure(err) from None


# --------------------------------------------------------------------------- the episode


def _load(run_dir: Path | str, seed: int):
    """``apaa_jax.evaluate.load_trained_agents`` of a run directory, its seed index checked first from config.yaml
    (cheap, before the env is built and the checkpoint restored); ConfigError naming the key."""
    from apaa_jax.runs.rundir import read_config
    from apaa_jax.evaluate import load_trained_agents, run_dir_errors

    with run_dir_errors():
        num_seeds = int(read_config(run_dir).get("num_seeds", 1))
    if not 0 <= seed < num_seeds:
        raise ConfigError(f"seed: the run has seed indices 0..{num_seeds - 1}; got {seed}")
    return load_trained_agents(run_dir)


def _require_model(trainer) -> None:
    """ConfigError unless the trainer's env has a MuJoCo model (the pure-JAX pendulum has none)."""
    if getattr(getattr(trainer.env.env, "sys", None), "mj_model", None) is None:
        raise ConfigError(f"run_dir: the run's env {trainer.cfg.env!r} is pure JAX and has no MuJoCo model to "
                          f"render; html and mp4 need an MJX env (ant, halfcheetah, hopper, walker2d, humanoid)")


def _play(trainer, agent, steps: int, key) -> Rollout:
    """Roll out ``agent``'s policy mean for at most ``steps`` steps in one env of ``trainer.env``.

    ``key``: an int seeds ``PRNGKey``; a PRNG key array is used as it is.
    """
    import jax
    import jax.numpy as jnp
    from brax.base import State

    env = trainer.env
    # A host array either way, so that the program (and its compile cache entry) does not depend on
    # where a key array lives.
    key = np.asarray(jax.random.PRNGKey(key) if isinstance(key, (int, np.integer)) else key)

    def frame(sim) -> State:  # the pipeline state of the batch's one env, without the MJX extras
        ps = jax.tree.map(lambda x: x[0], sim.pipeline_state)
        return State(q=ps.q, qd=ps.qd, x=ps.x, xd=ps.xd, contact=None)

    @jax.jit
    def episode(agent, key):
        state = env.reset(key[None])

        def step(carry, _):
            state, alive = carry
            action = trainer.policy_mean(agent, state.sim.obs)
            state, transition, info = env.step(state, action, auto_reset=False)
            out = dict(frame=frame(state.sim), reward=transition.reward[0], alive=alive, terminal=info.terminal[0])
            return (state, alive & ~(info.terminal[0] | info.truncated[0])), out

        _, out = jax.lax.scan(step, (state, jnp.ones((), bool)), None, length=steps)
        return frame(state.sim), out

    first, out = jax.device_get(episode(agent, key))
    n = int(np.sum(out["alive"]))  # the steps taken before the episode ended
    frames = [first] + [jax.tree.map(lambda x, i=i: x[i], out["frame"]) for i in range(n)]
    return Rollout(env=env.env, states=frames, rewards=np.asarray(out["reward"][:n]),
                   terminated=bool(np.any(out["terminal"][:n])))


def rollout(run_dir: Path | str, seed: int = 0, steps: int = 0, key=0) -> Rollout:
    """One episode of the policy mean of seed index ``seed`` of a run's newest checkpoint.

    At most ``steps`` steps (0 = the run's ``episode_length``); ``key`` (an int or a PRNG key)
    draws the initial state, as ``VectorEnv.reset`` does for one env. Raises ConfigError for an
    unusable run directory, a seed index outside the run, or an env without a MuJoCo model.
    """
    import jax

    if steps < 0:
        raise ConfigError(f"steps: must be at least 0 (0 = the run's episode length); got {steps}")
    trainer, agents, _ = _load(run_dir, seed)
    _require_model(trainer)
    agent = jax.tree.map(lambda x: x[seed], agents)
    return _play(trainer, agent, steps or trainer.env.episode_length, key)


# --------------------------------------------------------------------------- writers


def html(episode: Rollout, height: int = 480) -> str:
    """Brax's interactive viewer of ``episode`` as one HTML page (played back at the env's real time step)."""
    from brax.io import html as brax_html

    sys_ = episode.env.sys.tree_replace({"opt.timestep": episode.env.dt})
    return brax_html.render(sys_, episode.states, height=height)


def render_html(episode: Rollout, path: Path | str) -> Path:
    """Write ``html(episode)`` to ``path``; returns it."""
    return atomic_write.write_text(path, html(episode))


def _video_writer():
    """imageio's v2 API; RenderError if imageio or its ffmpeg plugin is missing."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the MP4 writer imageio uses)
    except ImportError as err:
        raise RenderError(f"out: writing MP4 needs imageio and imageio-ffmpeg ({err}); "
                          f"pip install imageio imageio-ffmpeg") from None
    return imageio


def _camera(model: Any) -> int:
    """The model's ``track`` camera if it has one (all five MJX tasks do), else MuJoCo's free camera."""
    import mujoco

    return max(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track"), -1)


def _frames(episode: Rollout, renderer: Any) -> list[np.ndarray]:
    """One RGB image per state: its qpos and qvel set on an ``MjData``, then ``mj_forward``."""
    import mujoco

    model = renderer.model
    data = mujoco.MjData(model)
    camera = _camera(model)
    images = []
    for state in episode.states:
        data.qpos[:] = np.asarray(state.q)
        data.qvel[:] = np.asarray(state.qd)
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=camera)
        images.append(renderer.render().copy())
    return images


def _write_mp4(episode: Rollout, path: Path, renderer: Any) -> Path:
    """Draw ``episode`` with ``renderer`` and write it to ``path`` as an MP4 at the env's real time step."""
    imageio = _video_writer()
    images = _frames(episode, renderer)
    fps = max(1, round(1.0 / float(episode.env.dt)))
    with atomic_write.via_temporary(path, keep_suffix=True) as tmp, warnings.catch_warnings():  # ffmpeg reads .mp4
        # imageio-ffmpeg starts ffmpeg with subprocess (fork then exec at once), which JAX warns about
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        imageio.mimwrite(tmp, images, fps=fps, format="FFMPEG", macro_block_size=1)
    return path


def render_mp4(episode: Rollout, path: Path | str, width: int = 640, height: int = 480) -> Path:
    """Write ``episode`` as an MP4 at real time (one frame per state); returns the path.

    Raises RenderError naming the GL backend if MuJoCo cannot open a context here.
    """
    with contextlib.closing(_open_renderer(episode.env.sys.mj_model, width, height)) as renderer:
        return _write_mp4(episode, Path(path), renderer)


def _format(out: Path | str) -> str:
    """The suffix of ``out`` (.html or .mp4); ConfigError naming ``out`` for any other."""
    suffix = Path(out).suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"out: expected a file ending in {' or '.join(FORMATS)}; got {str(out)!r}")
    return suffix


def render(run_dir: Path | str, out: Path | str, *, seed: int = 0, steps: int = 0, key=0, width: int = 640,
           height: int = 480) -> Rollout:
    """Roll out a run's policy (see ``rollout``) and write it to ``out`` (.html or .mp4); returns the episode.

    For an MP4 the GL backend is tried first, so a machine without one fails at once
    (RenderError); nothing is written unless it is complete.
    """
    out = Path(out)
    mp4 = _format(out) == ".mp4"
    if mp4:  # fail before anything is loaded or compiled
        _check_size(width, height)
        _video_writer()
        check_gl()
    episode = rollout(run_dir, seed=seed, steps=steps, key=key)
    if mp4:
        render_mp4(episode, out, width, height)
    else:
        render_html(episode, out)
    return episode


# --------------------------------------------------------------------------- command line


def _parse(argv: Sequence[str]) -> dict[str, Any]:
    """The CLI's arguments, checked (ConfigError naming the key) before anything is loaded."""
    args = parse_overrides(argv)
    unknown = sorted(set(args) - set(_KEYS))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key; expected {', '.join(_KEYS)}")
    for name in ("run_dir", "out"):
        if not args.get(name):
            raise ConfigError(f"{name}: missing; expected run_dir=DIR out=FILE.html|FILE.mp4")
    _format(args["out"])
    parsed = dict(run_dir=args["run_dir"], out=args["out"])
    for name, default in (("seed", 0), ("steps", 0), ("key", 0), ("width", 640), ("height", 480)):
        parsed[name] = int_argument(args, name, default)
    return parsed


def main(argv: Sequence[str] | None = None) -> int:
    argv = arguments(argv)
    if asks_for_help(argv):
        print(USAGE)
        return 0
    try:
        args = _parse(argv)
        if args["out"].lower().endswith(".mp4"):
            choose_gl_backend()  # before brax imports MuJoCo
        from apaa_jax.runs.compile_cache import enable_persistent_cache

        enable_persistent_cache()  # a second render of the run skips the rollout's compile
        episode = render(**args)
    except ConfigError as err:
        return fail(err, 2)
    except RenderError as err:
        return fail(err, 3)
    ending = "terminated" if episode.terminated else "not terminated: cut by the time limit or steps"
    print(f"{args['out']}: {len(episode.states)} frames, return {episode.episode_return:.3f} ({ending})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
