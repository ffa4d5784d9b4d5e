"""Watching a policy: one episode of a tiny trained hopper run as Brax's HTML viewer and as an MP4.

The session's tiny hopper run (conftest; test_tasks.py uses it too) and one episode rolled out of
its checkpoint. The CLI's bad inputs exit 2 with one line naming the key, and a missing GL backend
exits 3 before the run is even loaded; none of them writes a file. A failure to render that is not a
missing backend is raised as it is; the MP4 test skips only where ``render.gl_unavailable`` says this
machine cannot render at all.
"""

from __future__ import annotations

import base64
import json
import re
import zlib
from pathlib import Path

import jax
import numpy as np
import pytest

from apaa_jax import render
from apaa_jax.config import build_config
from apaa_jax.runs.loop import train
from conftest import TINY, TINY_TASK


@pytest.fixture(scope="module")
def hopper(tiny_hopper):
    """The session's tiny trained hopper run (TrainResult, conftest); its run directory ends with a checkpoint."""
    return tiny_hopper.result


@pytest.fixture(scope="module")
def first_eval_key(hopper):
    """The initial-state key of seed 0's first episode in the run's last evaluation."""
    trainer = hopper.trainer
    keys = trainer.eval_keys(hopper.rows[-1]["epoch"])
    return jax.random.split(keys[0], trainer.cfg.eval_episodes)[0]


@pytest.fixture(scope="module")
def episode(hopper, first_eval_key):
    return render.rollout(hopper.run_dir, key=first_eval_key)


def embedded_system(page: str) -> dict:
    """The JSON that Brax's viewer page carries (base64 of zlib), decoded."""
    match = re.search(r'var system = "([A-Za-z0-9+/=]+)"', page)
    assert match, "no embedded system in the page"
    return json.loads(zlib.decompress(base64.b64decode(match.group(1))))


def test_the_rollout_replays_the_evaluations_episode(hopper, first_eval_key, episode):
    """From the same initial state, the rollout scores what the trainer's evaluation scored, and stops
    where that episode ended (no auto-reset)."""
    trainer = hopper.trainer
    evaluation = jax.device_get(trainer.evaluate(hopper.state.agent, trainer.eval_keys(hopper.rows[-1]["epoch"])))
    assert evaluation["eval_return"][0] == pytest.approx(hopper.rows[-1]["eval_return"][0])
    assert episode.episode_return == pytest.approx(float(evaluation["episode_returns"][0, 0]), rel=1e-4, abs=1e-4)
    assert len(episode.states) == len(episode.rewards) + 1
    steps = len(episode.rewards)
    assert 0 < steps <= TINY_TASK["episode_length"]
    assert episode.terminated or steps == TINY_TASK["episode_length"]
    positions = np.stack([np.asarray(s.q) for s in episode.states])
    assert np.all(np.abs(np.diff(positions, axis=0)).sum(axis=1) > 0)  # every step moved the hopper


def test_the_html_page_holds_the_trajectory(episode, tmp_path):
    path = render.render_html(episode, tmp_path / "policy.html")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.html"]  # no temporary file left
    system = embedded_system(path.read_text())
    frames = system["states"]["x"]
    assert len(frames) == len(episode.states)
    for frame, state in zip(frames, episode.states):
        np.testing.assert_allclose(frame["pos"], np.asarray(state.x.pos), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(frame["rot"], np.asarray(state.x.rot), rtol=1e-6, atol=1e-6)
    assert system["opt"]["timestep"] == pytest.approx(float(episode.env.dt))  # plays back at real time
    assert len(system["geoms"]) > 1


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio reads the video through an ffmpeg process
def test_the_mp4_has_one_frame_per_state(episode, tmp_path):
    """Skipped only where MuJoCo's GL backend cannot render at all (``render.gl_unavailable``, checked
    before the MP4 is attempted; .ci/run installs OSMesa so that CI runs it): any error of the MP4 path fails."""
    import imageio.v2 as imageio

    if (reason := render.gl_unavailable()) is not None:
        pytest.skip(f"no GL backend for MuJoCo here: {reason}")
    path = render.render_mp4(episode, tmp_path / "policy.mp4", width=320, height=240)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.mp4"]
    reader = imageio.get_reader(path)
    try:
        frames = [np.asarray(f) for f in reader]
        fps = reader.get_meta_data()["fps"]
    finally:
        reader.close()
    assert len(frames) == len(episode.states)
    assert frames[0].shape == (240, 320, 3)
    assert fps == pytest.approx(1.0 / float(episode.env.dt), rel=0.01)
    assert all(f.std() > 5 for f in frames)  # a scene, not a blank image
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1  # the hopper moved


def test_the_cli_writes_the_html(hopper, tmp_path, capsys):
    out = tmp_path / "sub" / "policy.html"
    assert render.main([f"run_dir={hopper.run_dir}", f"out={out}", "key=3"]) == 0
    printed = capsys.readouterr().out
    frames = len(embedded_system(out.read_text())["states"]["x"])
    assert f"{frames} frames" in printed
    assert 2 <= frames <= TINY_TASK["episode_length"] + 1


# --------------------------------------------------------------------------- refusals


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    """A one-epoch pendulum run: the program of test_checkpoint.py's runs (one compile for both)."""
    cfg = build_config({**TINY, "total_steps": 200, "eval_every": 200, "warmup_steps": 300})
    return train(cfg, run_dir=tmp_path_factory.mktemp("pendulum") / "run", progress=False).run_dir


def refused(argv, capsys, out: Path, code: int = 2) -> str:
    """Run the CLI, check it exits ``code`` with one ``error:`` line and writes nothing; return the line."""
    assert render.main(argv) == code
    err = capsys.readouterr().err.strip()
    assert re.match(r"error: [\w.']+: ", err) and "\n" not in err, err  # the key first, on one line
    assert not out.parent.exists() or not any(out.parent.iterdir())
    return err


@pytest.mark.parametrize("args,message", [
    ([], "run_dir: missing"),
    (["run_dir={run}"], "out: missing"),
    (["run_dir={run}", "out={out}.gif"], "out: expected a file ending in .html or .mp4"),
    (["run_dir={run}", "out={out}.html", "fps=30"], "fps: unknown key"),
    (["run_dir={run}", "out={out}.html", "steps=ten"], "steps: expected an integer, got 'ten'"),
    (["run_dir={run}", "out={out}.html", "steps=-1"], "steps: must be at least 0"),
    (["run_dir={run}", "out={out}.html", "seed=1"], "seed: the run has seed indices 0..0; got 1"),
    (["run_dir={empty}", "out={out}.html"], "is not a run directory"),
    (["run_dir={run}", "out={out}.mp4", "width=0"], "width: must be at least 1"),
    (["run_dir", "out={out}.html"], "'run_dir': overrides are key=value"),
], ids=lambda a: (" ".join(a) or "no arguments") if isinstance(a, list) else None)
def test_bad_input_exits_2_with_one_line_naming_the_key(args, message, hopper, tmp_path, capsys):
    out = tmp_path / "out" / "policy"
    empty = tmp_path / "empty"
    empty.mkdir()
    argv = [a.format(run=hopper.run_dir, empty=empty, out=out) for a in args]
    err = refused(argv, capsys, out)
    assert message in err, err


def test_an_env_without_a_mujoco_model_is_refused(pendulum_run, tmp_path, capsys):
    out = tmp_path / "out" / "policy.html"
    err = refused([f"run_dir={pendulum_run}", f"out={out}"], capsys, out)
    assert "run_dir:" in err and "'pendulum'" in err and "no MuJoCo model" in err


def test_no_gl_backend_exits_3_naming_it_before_loading_the_run(tmp_path, capsys, monkeypatch):
    """A machine whose backend cannot render (the probe of a fresh process fails too)."""
    import mujoco

    def no_context(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded into this process")

    def no_load(*args, **kwargs):
        raise AssertionError("the run was loaded although the MP4 cannot be drawn")

    probed = []
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(mujoco, "Renderer", no_context)
    monkeypatch.setattr(render, "_probe", lambda backend: probed.append(backend) or "libOSMesa.so: cannot open")
    monkeypatch.setattr(render, "_load", no_load)
    out = tmp_path / "out" / "policy.mp4"
    err = refused([f"run_dir={tmp_path / 'no-run'}", f"out={out}"], capsys, out, code=3)
    assert err.startswith("error: out: ") and "MUJOCO_GL=osmesa failed (FatalError: an OpenGL" in err
    assert "apt-get install libosmesa6" in err and "MUJOCO_GL=egl" in err
    assert probed == [render.backend_in_use()]  # the backend this process's MuJoCo renders with, checked


@pytest.mark.parametrize("error", [ValueError("a width the model's framebuffer lacks"),
                                   AttributeError("'NoneType' object has no attribute 'model'")],
                         ids=lambda e: type(e).__name__)
def test_an_error_that_is_not_a_missing_gl_backend_is_raised_as_it_is(error, episode, tmp_path, monkeypatch):
    """Where the backend renders (the fresh process's probe succeeds), a failure to open the renderer is a
    bug to see, not "no GL backend" (no RenderError, so no exit 3 and no skip): nothing is written."""
    import mujoco

    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr(mujoco, "Renderer", broken)
    monkeypatch.setattr(render, "_probe", lambda backend: "")
    with pytest.raises(type(error)) as raised:
        render.render_mp4(episode, tmp_path / "policy.mp4")
    assert raised.value is error and not isinstance(raised.value, render.RenderError)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(type(error)):
        render.check_gl()


def test_gl_unavailable_names_the_backend_in_use_and_its_probe(monkeypatch):
    """The explicit check: None where the backend of this process renders in a fresh one, else why not."""
    backend = render.backend_in_use()
    monkeypatch.setattr(render, "_probe", lambda b: "" if b == backend else "not asked")
    assert render.gl_unavailable() is None
    monkeypatch.setattr(render, "_probe", lambda b: f"{b}: no display")
    assert render.gl_unavailable() == f"MUJOCO_GL={backend} cannot render here ({backend}: no display)"


def test_a_failing_backend_is_reported_by_the_probe(monkeypatch):
    """A backend that cannot render is found out in a subprocess, with MuJoCo's reason."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    reason = render._probe("glfw")  # GLFW needs a display
    assert reason and "\n" not in reason
