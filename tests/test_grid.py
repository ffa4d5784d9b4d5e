"""experiments/run_grid.py (the command over apaa_jax.studies.grid) on a tiny pendulum grid (2 algorithms
× 2 seeds × 3 evaluations), then experiments/plot.py on its results.

One uninterrupted grid (run with --parallel 2, so through worker processes) is the reference.
Another grid is killed with SIGKILL once its first cell has a checkpoint, its second cell is
stopped by the time limit after one epoch over a directory left without a checkpoint, and then
the same command is run again: it must continue both cells and end with the reference's results;
a third is stopped by GNU timeout and continued the same way. A kill or a signal lands where the
grid is held or paused by its test hooks (test_checkpoint's ``Child``, ``apaa_jax.runs.testhooks``).
The subprocesses and this process share the session's persistent XLA cache (conftest), so only
the reference pays the compiles; what needs no subprocess runs ``main`` in this process.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from test_checkpoint import Child

from apaa_jax.analysis import layout, results, stats
from apaa_jax.runs import rundir
from apaa_jax.runs.resume import config_differences
from apaa_jax.config import config_to_dict
from apaa_jax.studies import grid as scheduler
from apaa_jax.studies.spec import from_options
from experiments import run_grid

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "experiments" / "run_grid.py"
CELLS = ("pendulum-apaa", "pendulum-ddpg")
ARGS = ["--envs", "pendulum", "--algos", "apaa,ddpg", "--seeds", "2", "--name", "tiny", "--preset", "none",
        "--set", "agent.hidden_sizes=32,32", "batch_size=64", "buffer_size=5000", "total_steps=600",
        "eval_every=200", "eval_episodes=2", "warmup_steps=200", "checkpoint_every=200", "tensorboard=false"]


def planned(*argv: str) -> list[scheduler.Cell]:
    """The cells of the grid the command line ``argv`` asks for."""
    return scheduler.plan(grid_spec(*argv))


def grid_spec(*argv: str) -> scheduler.GridSpec:
    return from_options(scheduler.GridSpec, run_grid.parse_args(argv))


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": path}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(tmp_path_factory.mktemp("xla-cache")))
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    return env


def roots(root: Path) -> list[str]:
    return ["--runs-root", str(root / "runs"), "--results-root", str(root / "results")]


def grid(env, root: Path, *extra: str, timeout: int = 400) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *ARGS, *roots(root), *extra], env=env, capture_output=True,
                          text=True, timeout=timeout)


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(env, tmp_path_factory) -> Path:
    """The uninterrupted grid, two cells at once in worker processes; no test may change it."""
    root = tmp_path_factory.mktemp("reference")
    proc = grid(env, root, "--parallel", "2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert all(f"[{c}] worker" in proc.stdout for c in CELLS), proc.stdout
    return root


def assert_same_results(root: Path, reference: Path) -> None:
    got, want = (results.load_results(layout.grid_folder(r / "results", "tiny")) for r in (root, reference))
    assert [c.name for c in got] == [c.name for c in want] == list(CELLS)
    for a, b in zip(got, want):
        assert a.finished and b.finished and a.seeds == b.seeds == [0, 1]
        np.testing.assert_array_equal(a.env_steps, [200, 400, 600])
        np.testing.assert_array_equal(a.env_steps, b.env_steps)
        np.testing.assert_array_equal(a.eval_return, b.eval_return)
        np.testing.assert_array_equal(a.value_bias, b.value_bias)  # NaN on pendulum: it never terminates
        assert config_differences(a.config, b.config) == []
        assert a.versions["jax"] and a.device.startswith("cpu")


def test_reference_results_hold_the_runs_curves(reference):
    cells = results.load_results(layout.grid_folder(reference / "results", "tiny"))
    for cell in cells:
        rows = rundir.read_metrics(reference / "runs" / "tiny" / cell.name)
        np.testing.assert_allclose(cell.eval_return, np.array([r["eval_return"] for r in rows]).T, rtol=1e-5)
        assert cell.total_steps == 600 and cell.config["algo"] == cell.algo
    spec = json.loads((layout.grid_folder(reference / "results", "tiny") / "grid.json").read_text())
    assert spec["cells"] == list(CELLS) and spec["seeds"] == 2
    # What lands in a results folder names no folder of this machine (results may be committed).
    assert spec["runs"] == "RUNS/tiny" and "--runs-root RUNS --results-root RESULTS" in spec["command"]
    assert str(reference) not in (layout.grid_folder(reference / "results", "tiny") / "grid.json").read_text()
    for path in layout.grid_folder(reference / "results", "tiny").glob("*.json"):
        assert str(reference) not in path.read_text(), path.name


def test_interrupted_grid_continues_to_the_same_results(env, reference, tmp_path, capsys):
    runs = tmp_path / "runs" / "tiny"
    # 1. SIGKILL the grid as soon as its first cell has saved a checkpoint.
    with Child([sys.executable, str(SCRIPT), *ARGS, *roots(tmp_path)], env, hold="saved 200") as proc:
        assert proc.wait_for("saved 200"), proc.finish()[1]
        proc.signal(signal.SIGKILL)
        assert proc.finish()[0] == -signal.SIGKILL
    assert (runs / CELLS[0] / "checkpoints" / "200").is_dir() and not (runs / CELLS[1]).exists()

    # 2. The second cell: a directory without a checkpoint (as a kill before the first save leaves
    #    it) is started afresh, and the time limit stops it after one epoch, with a checkpoint.
    cells = planned(*ARGS, *roots(tmp_path))
    (runs / CELLS[1]).mkdir(parents=True)
    (runs / CELLS[1] / "config.yaml").write_text(yaml.safe_dump(config_to_dict(cells[1].cfg)))
    (runs / CELLS[1] / "metrics.jsonl").write_text('{"env_steps": 200, "eval_return": [0.0, 0.0]}\n')
    assert [scheduler.cell_state(c) for c in cells] == ["started", "new"]
    assert scheduler.run_cell(cells[1], 1e-9, grid="tiny", device="cpu:test") == "unfinished"
    partial = results.read_cell(layout.grid_folder(tmp_path / "results", "tiny") / f"{CELLS[1]}.json")
    assert not partial.finished and partial.env_steps.tolist() == [200] and partial.eval_return[0, 0] != 0.0
    assert scheduler.cell_state(cells[1]) == "started"

    # 3. The same command again continues both cells and ends where the uninterrupted grid did.
    capsys.readouterr()
    assert run_grid.main([*ARGS, *roots(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert all(f"[{c}] continuing" in out for c in CELLS), out
    assert_same_results(tmp_path, reference)

    # 4. Once more: every cell is done, nothing trains and no results file is rewritten.
    before = snapshot(layout.grid_folder(tmp_path / "results", "tiny"))
    assert run_grid.main([*ARGS, *roots(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "continuing" not in out and "starting" not in out and "2/2 cells done" in out, out
    after = snapshot(layout.grid_folder(tmp_path / "results", "tiny"))
    assert {k: v for k, v in after.items() if k != "grid.json"} == {k: v for k, v in before.items()
                                                                    if k != "grid.json"}


def test_cohort_grid_stops_and_continues_as_one_to_the_same_results(reference, tmp_path, capsys):
    cells = planned(*ARGS, *roots(tmp_path), "--cohort")
    assert scheduler.cohort_groups(cells) == [cells]  # both new: one group
    statuses = scheduler.run_cohort(cells, 1e-9, grid="tiny", device="cpu:test")  # one epoch, then the limit
    assert statuses == {c: "unfinished" for c in CELLS}
    assert [scheduler.cell_state(c) for c in cells] == ["started", "started"]
    capsys.readouterr()
    assert run_grid.main([*ARGS, *roots(tmp_path), "--cohort"]) == 0
    out = capsys.readouterr().out
    assert f"[{', '.join(CELLS)}] continuing as one cohort" in out, out
    assert_same_results(tmp_path, reference)  # the same numbers as the cells trained apart


def test_time_limit_leaves_cells_for_the_next_run_with_exit_75(tmp_path, capsys, monkeypatch):
    """Almost no time left whenever asked: the first cell runs its one epoch (a first epoch always runs)
    and stops at a checkpoint; the second, with less time left than that epoch took, is not started."""
    monkeypatch.setattr(scheduler, "_time_left", lambda deadline: None if deadline is None else 1e-9)
    assert run_grid.main([*ARGS, *roots(tmp_path), "--time-limit", "10"]) == 75
    out = capsys.readouterr().out
    assert f"[{CELLS[0]}] unfinished" in out and f"{CELLS[1]}: not started (time limit)" in out, out
    assert run_grid.main([*ARGS, *roots(tmp_path), "--status"]) == 0
    states = dict(line.split()[:2] for line in capsys.readouterr().out.splitlines())
    assert states == {CELLS[0]: "started", CELLS[1]: "new"}


def test_a_grid_stopped_by_timeout_continues_to_the_same_results(env, reference, tmp_path, capsys):
    """GNU timeout signals the grid and its process group (a burst: one request): the running cell stops
    after its epoch with a checkpoint, no other starts, the grid exits 75; the same command continues it.
    SIGALRM is what timeout's own timer sends it when the time is up."""
    cmd = ["timeout", "--preserve-status", "-s", "TERM", "600", sys.executable, str(SCRIPT), *ARGS, *roots(tmp_path)]
    with Child(cmd, env, pause="epoch 1 done") as grid_run:
        assert grid_run.wait_for("epoch 1 done"), grid_run.finish()[1]
        grid_run.signal(signal.SIGALRM)
        code, err = grid_run.finish()
    assert code == 75, err
    assert err.count("stopping every running cell after its epoch with a checkpoint") == 1, err
    assert "stopping the cells now" not in err and "stopped by SIGTERM; rerun the same command to continue" in err, err
    assert [scheduler.cell_state(c) for c in planned(*ARGS, *roots(tmp_path))] == \
        ["started", "new"]
    partial = results.read_cell(layout.grid_folder(tmp_path / "results", "tiny") / f"{CELLS[0]}.json")
    assert partial.env_steps.tolist() == [200, 400]
    capsys.readouterr()
    assert run_grid.main([*ARGS, *roots(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"[{CELLS[0]}] continuing" in out and f"[{CELLS[1]}] starting" in out, out
    assert_same_results(tmp_path, reference)


@pytest.mark.parametrize("left_after_first, second_starts", [(50.0, False), (500.0, True)])
def test_no_cell_starts_with_less_time_left_than_a_first_epoch_took(tmp_path, monkeypatch, left_after_first,
                                                                    second_starts):
    """A first epoch runs to its end past the limit, so run_here starts no cell once the time left
    is shorter than the first epoch (100 s here, reported by the cell before) took."""
    cells = planned(*ARGS, *roots(tmp_path))
    clock = {"now": 1000.0}
    started = []

    def fake_run_cell(cell, time_left, *, grid, device, on_first_epoch=None):
        started.append(cell.name)
        on_first_epoch(100.0)
        clock["now"] = deadline - left_after_first  # the cell used the rest of its time
        return "unfinished"

    deadline = clock["now"] + 1000.0
    monkeypatch.setattr(scheduler, "run_cell", fake_run_cell)
    monkeypatch.setattr(scheduler, "_time_left", lambda d: d - clock["now"])
    monkeypatch.setattr(scheduler.results, "device_name", lambda: "cpu:test")
    statuses = scheduler.run_here(cells, deadline, "tiny")
    assert started == (list(CELLS) if second_starts else [CELLS[0]])
    assert statuses[CELLS[1]] == ("unfinished" if second_starts else "not started (time limit)")


def test_changed_config_is_refused_and_nothing_changes(reference, capsys):
    before = snapshot(reference)
    changed = ["batch_size=32" if arg == "batch_size=64" else arg for arg in ARGS]
    assert run_grid.main([*changed, *roots(reference)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    assert "batch_size (saved 64, asked 32)" in err
    assert snapshot(reference) == before


@pytest.mark.parametrize("extra, message", [
    (["--envs", "cartpole"], "env: unknown env 'cartpole'; allowed: ant, halfcheetah, hopper"),
    (["--algos", "apaa,ppo"], "algo: unknown algorithm 'ppo'; allowed: apaa, ddpg, td3, sac, sac_t, brac"),
    (["--set", "algo=sac"], "algo: set by the grid (--algos)"),
    (["--set", "agent.alpha=-1"], "agent.alpha: must be in [0, inf)"),
    (["--set", "batch_size=32"], "batch_size: given twice (batch_size=64 and batch_size=32); give each key once"),
    (["--only", "pendulum:sac"], "--only: pendulum:sac not in the grid; allowed: pendulum:apaa, pendulum:ddpg"),
    (["--parallel", "0"], "--parallel: must be at least 1"),
    (["--time-limit", "-5"], "--time-limit: must be positive"),
    (["--cohort", "--parallel", "2"], "--cohort: trains on one device in this process; use it with --parallel 1"),
    (["--gpus", "0,x", "--parallel", "2"], "argument --gpus: comma-separated GPU ids (0, 1, ...) are needed; got '0,x'"),
    (["--gpus", "0,1"], "--gpus: pins the --parallel workers to GPUs; use it with --parallel 2 or more"),
    (["--gpus", "0,1", "--parallel", "2", "--set", "devices=0"], "--gpus: each worker sees one GPU; drop --set devices"),
])
def test_bad_input_exits_2_with_one_line(extra, message, tmp_path, capsys):
    try:
        code = run_grid.main([*ARGS, *roots(tmp_path), *extra])
    except SystemExit as exit:  # argparse's errors
        code = exit.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: ") and "\n" not in err and message in err, err
    assert not any(tmp_path.iterdir())


def test_gpus_outside_the_visible_ones_are_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4,6")
    with pytest.raises(SystemExit) as exit:
        run_grid.main([*ARGS, *roots(tmp_path), "--parallel", "2", "--gpus", "1,2"])
    err = capsys.readouterr().err.strip()
    assert exit.value.code == 2 and "--gpus: CUDA_VISIBLE_DEVICES=4,6 makes ids 0 to 1 visible; got 1,2" in err, err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("environ, parallel, gpus, slot, fraction, visible", [
    ({}, 4, None, 3, "0.188", None),  # 0.75 / 4 workers, all on every GPU
    ({"XLA_PYTHON_CLIENT_MEM_FRACTION": "0.5"}, 2, None, 0, "0.250", None),
    ({}, 4, [0, 1], 3, "0.375", "1"),  # two workers per GPU; slot 3 -> gpus[1]
    ({}, 3, [2, 5], 2, "0.375", "2"),  # ceil(3 / 2) = 2 share a GPU
    ({"CUDA_VISIBLE_DEVICES": "4,6"}, 2, [1, 0], 0, "0.750", "6"),  # an id counts within CUDA_VISIBLE_DEVICES
])
def test_worker_environment_splits_memory_and_pins_one_gpu(environ, parallel, gpus, slot, fraction, visible):
    env = scheduler.worker_environment(environ, parallel, gpus, slot)
    assert env["XLA_PYTHON_CLIENT_MEM_FRACTION"] == fraction
    assert env.get("CUDA_VISIBLE_DEVICES") == visible
    set_here = ("XLA_PYTHON_CLIENT_MEM_FRACTION", "CUDA_VISIBLE_DEVICES")
    assert {k: v for k, v in env.items() if k not in set_here} == {k: v for k, v in environ.items() if k not in set_here}
    assert "CUDA_VISIBLE_DEVICES" in env or "CUDA_VISIBLE_DEVICES" not in environ  # never dropped


def test_a_finished_workers_gpu_goes_to_the_next_cell(tmp_path, monkeypatch, capsys):
    """Three cells, two workers on GPUs 0 and 1: the second cell ends first, so the third takes GPU 1."""
    polls_until_done = {"apaa": 3, "ddpg": 1, "sac": 1}
    started = []

    class FakeWorker:
        def __init__(self, cmd, env, stdout, stderr, start_new_session=False):
            (only,) = json.loads(cmd[-1])["spec"]["only"]  # scheduler.worker_command: the grid with its one cell
            self.algo = only.split(":")[1]
            self.pid, self.returncode, self.polls = len(started), None, 0
            started.append((self.algo, env["CUDA_VISIBLE_DEVICES"], env["XLA_PYTHON_CLIENT_MEM_FRACTION"]))

        def poll(self):
            self.polls += 1
            if self.polls >= polls_until_done[self.algo]:
                self.returncode = 0
            return self.returncode

    monkeypatch.setattr(scheduler.subprocess, "Popen", FakeWorker)
    monkeypatch.setattr(scheduler.time, "sleep", lambda s: None)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    spec = grid_spec(*ARGS, "--algos", "apaa,ddpg,sac", *roots(tmp_path), "--parallel", "2", "--gpus", "0,1")
    statuses = scheduler.run_workers(scheduler.plan(spec), spec, deadline=None)
    assert started == [("apaa", "0", "0.750"), ("ddpg", "1", "0.750"), ("sac", "1", "0.750")]
    assert statuses == {"pendulum-apaa": "done", "pendulum-ddpg": "done", "pendulum-sac": "done"}
    out = capsys.readouterr().out
    assert "[pendulum-sac] worker 2 started on GPU 1" in out, out


def test_plot_regenerates_figures_and_table_from_the_grid_results(env, reference, tmp_path):
    folder = layout.grid_folder(reference / "results", "tiny")
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "plot.py"), str(folder), "--out", str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    for name in ("fig2_learning_curves", "fig5_value_bias"):
        assert (tmp_path / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert (tmp_path / f"{name}.csv").read_text().startswith("env,algo,field,env_steps,seeds,smooth,mean,low,high")
    assert not (tmp_path / "fig3_apaa_vs_sac_t.png").exists()  # no SAC-t in this grid
    lines = (tmp_path / "table_returns.csv").read_text().splitlines()
    rows = [dict(zip(lines[0].split(","), line.split(","))) for line in lines[1:]]
    cells = results.load_results(folder)
    assert [r["algo"] for r in rows] == ["apaa", "ddpg"] and rows[1]["reference"] == "apaa"
    for row, cell in zip(rows, cells):
        final = stats.final_return(cell.eval_return)
        assert float(row["final"]) == pytest.approx(final.mean(), rel=1e-5)
    want = stats.final_return(cells[0].eval_return).mean() - stats.final_return(cells[1].eval_return).mean()
    assert float(rows[1]["final_diff"]) == pytest.approx(want, rel=1e-5)
    assert (tmp_path / "table_returns.md").is_file()
