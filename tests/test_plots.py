"""apaa_jax.analysis.results (run directory → cells → files → cells) and apaa_jax.analysis.plots / experiments/plot.py,
on synthetic cells and a hand-written run directory (no training)."""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from apaa_jax.analysis import layout, results, stats
from apaa_jax.agents import ALGORITHMS
from apaa_jax.config import DEFAULT_PRESET, build_config, config_to_dict

from conftest import TINY

REPO = Path(__file__).resolve().parents[1]


def subprocess_env(**extra):
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "JAX_PLATFORMS": "cpu", **extra}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    return results.write_synthetic_results(tmp_path_factory.mktemp("synthetic"), envs=("hopper", "ant"),
                                           seeds=4, evaluations=12)


def assert_same_cell(a: results.CellResult, b: results.CellResult, rtol=1e-5):
    assert (a.env, a.algo, a.seeds, a.total_steps, a.finished) == (b.env, b.algo, b.seeds, b.total_steps, b.finished)
    np.testing.assert_array_equal(a.env_steps, b.env_steps)
    np.testing.assert_allclose(a.eval_return, b.eval_return, rtol=rtol)
    np.testing.assert_allclose(a.value_bias, b.value_bias, rtol=rtol, atol=1e-4)  # NaN where NaN
    np.testing.assert_allclose(a.value_bias_soft, b.value_bias_soft, rtol=rtol, atol=1e-4)
    np.testing.assert_allclose(a.env_steps_per_s, b.env_steps_per_s, rtol=rtol)
    assert sorted(a.metrics) == sorted(b.metrics)
    for name in a.metrics:
        np.testing.assert_allclose(a.metrics[name], b.metrics[name], rtol=rtol, atol=1e-6)


# --------------------------------------------------------------------------- results files


def test_cells_round_trip_through_json_to_six_digits(tmp_path):
    cells = results.synthetic_cells(envs=("hopper",), algos=("apaa", "sac"), seeds=3, evaluations=6)
    for cell in cells:
        back = results.read_cell(results.write_cell(cell, tmp_path))
        assert_same_cell(back, cell)
        assert np.isnan(back.value_bias[:, 0]).all() and back.synthetic and back.config == cell.config
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "hopper-apaa.csv", "hopper-apaa.json", "hopper-sac.csv", "hopper-sac.json"]


def test_tidy_csv_has_a_row_per_seed_and_evaluation(tmp_path):
    cell = results.synthetic_cells(envs=("hopper",), algos=("apaa",), seeds=3, evaluations=6)[0]
    results.write_cell(cell, tmp_path)
    lines = (tmp_path / "hopper-apaa.csv").read_text().splitlines()
    assert lines[0] == "env,algo,seed,env_steps,eval_return,value_bias,value_bias_soft"
    assert len(lines) == 1 + 3 * 6
    env, algo, seed, steps, ret, bias, soft = lines[2].split(",")  # seed 0, second evaluation
    assert (env, algo, seed, int(steps)) == ("hopper", "apaa", "0", int(cell.env_steps[1]))
    assert float(ret) == pytest.approx(cell.eval_return[0, 1], rel=1e-5)
    assert float(soft) == pytest.approx(cell.value_bias_soft[0, 1], rel=1e-5)
    assert lines[1].endswith(",,")  # the first evaluation's NaN biases are empty fields


def test_load_results_orders_cells_and_skips_other_json(synthetic):
    (synthetic / "grid.json").write_text(json.dumps({"name": "x"}))
    cells = results.load_results(synthetic)
    assert [c.name for c in cells[:3]] == ["ant-apaa", "ant-ddpg", "ant-td3"]  # registry order, not file order
    assert len(cells) == 12 and all(c.synthetic for c in cells)


def test_load_results_refuses_empty_and_damaged_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match="holds no results cells"):
        results.load_results(tmp_path)
    cell = results.synthetic_cells(envs=("hopper",), algos=("apaa",), evaluations=3)[0]
    path = results.write_cell(cell, tmp_path)
    data = json.loads(path.read_text())
    del data["eval_return"]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="damaged results cell"):
        results.load_results(tmp_path)


def fake_run(run_dir: Path, rows: list[dict], **overrides) -> None:
    """A run directory as the training loop writes it: config.yaml and metrics.jsonl."""
    cfg = build_config({**TINY, "num_seeds": 2, "total_steps": 600, "eval_every": 200, **overrides})
    run_dir.mkdir(parents=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config_to_dict(cfg)))
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_read_run_turns_metrics_rows_into_per_seed_curves(tmp_path):
    rows = [dict(env_steps=200, wall_s=5.0, env_steps_per_s=40.0, eval_return=[-1500.0, -1400.0], value_bias=[None, 2.5],
                 value_bias_soft=[None, 1.5], per_seed=dict(critic_gap=[0.5, -0.5], alpha=[0.1, 0.2])),
            dict(env_steps=400, wall_s=9.5, env_steps_per_s=44.5, eval_return=[-900.0, -1000.0], value_bias=[1.0, None],
                 value_bias_soft=[0.25, None], per_seed=dict(critic_gap=[1.0, None], alpha=[0.3, 0.4]))]
    fake_run(tmp_path / "run", rows, algo="sac", seed=3)
    with (tmp_path / "run" / "metrics.jsonl").open("a") as fh:
        fh.write('{"env_steps": 600, "eval_ret')  # a kill mid-write leaves half a last line
    cell = results.read_run_curves(tmp_path / "run")
    assert (cell.env, cell.algo, cell.seeds, cell.total_steps, cell.finished) == ("pendulum", "sac", [3, 4], 600, False)
    np.testing.assert_array_equal(cell.env_steps, [200, 400])
    np.testing.assert_array_equal(cell.eval_return, [[-1500.0, -900.0], [-1400.0, -1000.0]])
    np.testing.assert_array_equal(cell.value_bias, [[np.nan, 1.0], [2.5, np.nan]])
    np.testing.assert_array_equal(cell.wall_s, [5.0, 9.5])
    np.testing.assert_array_equal(cell.env_steps_per_s, [40.0, 44.5])
    assert_same_cell(results.read_cell(results.write_cell(cell, tmp_path / "cells")), cell)
    np.testing.assert_array_equal(cell.value_bias_soft, [[np.nan, 0.25], [1.5, np.nan]])
    assert list(cell.metrics) == ["critic_gap", "alpha"]
    np.testing.assert_array_equal(cell.metrics["critic_gap"], [[0.5, 1.0], [-0.5, np.nan]])
    np.testing.assert_array_equal(cell.metrics["alpha"], [[0.1, 0.3], [0.2, 0.4]])


def test_results_written_before_the_soft_bias_metrics_and_speed_read_as_missing(tmp_path):
    cell = results.synthetic_cells(envs=("hopper",), algos=("apaa",), seeds=2, evaluations=3)[0]
    path = results.write_cell(cell, tmp_path)
    data = json.loads(path.read_text())
    del data["value_bias_soft"], data["metrics"], data["env_steps_per_s"]
    path.write_text(json.dumps(data))
    old = results.read_cell(path)
    assert np.isnan(old.value_bias_soft).all() and old.value_bias_soft.shape == (2, 3) and old.metrics == {}
    assert np.isnan(old.env_steps_per_s).all() and old.env_steps_per_s.shape == (3,)
    rows = [dict(env_steps=200, eval_return=[1.0, 2.0], value_bias=[0.5, 0.5])]  # a run logged before them
    fake_run(tmp_path / "run", rows)
    run = results.read_run_curves(tmp_path / "run")
    assert np.isnan(run.value_bias_soft).all() and run.metrics == {} and np.isnan(run.env_steps_per_s).all()


def test_export_run_stamps_versions_and_commit(tmp_path):
    fake_run(tmp_path / "run", [dict(env_steps=600, wall_s=1.0, eval_return=[1.0, 2.0], value_bias=[0.5, 0.5])])
    config = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    (tmp_path / "run" / "config.yaml").write_text(yaml.safe_dump({**config, "run_dir": str(tmp_path / "run")}))
    cell = results.export_run(tmp_path / "run", tmp_path / "res", grid="g", device="cpu:test")
    back = results.read_cell(tmp_path / "res" / "pendulum-apaa.json")
    assert back.finished and back.grid == "g" and back.device == "cpu:test"
    assert back.versions["jax"] == cell.versions["jax"] is not None and back.versions["python"]
    assert back.config["agent"]["hidden_sizes"] == [32, 32]
    assert back.config["run_dir"] == "run"  # by its name: where it lay is this machine's business
    assert str(tmp_path) not in (tmp_path / "res" / "pendulum-apaa.json").read_text()


def test_find_results_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # tiny mode's folder goes there
    (tmp_path / "tmp").mkdir()
    root = tmp_path / "results"
    assert results.find_results(root, {"APAA_RESULTS": str(tmp_path)}) == tmp_path
    tiny = results.find_results(root, {"APAA_NOTEBOOK_TINY": "1"})
    cells = results.load_results(tiny)
    assert cells and all(c.synthetic for c in cells)
    with pytest.raises(FileNotFoundError, match="no grid under"):
        results.find_results(root, {})
    old, new = layout.grid_folder(root, "old"), layout.grid_folder(root, "new")
    results.write_synthetic_results(old, envs=("hopper",), algos=("apaa",), evaluations=2)
    results.write_synthetic_results(new, envs=("hopper",), algos=("apaa",), evaluations=2)
    os.utime(old / "hopper-apaa.json", (1, 1))
    assert results.newest_grid(root) == new == results.find_results(root, {})


# --------------------------------------------------------------------------- figures


def test_figures_keep_one_colour_per_algorithm_and_label_every_line(synthetic):
    from apaa_jax.analysis import plots

    cells = results.load_results(synthetic)
    fig = plots.learning_curves(cells)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title().split(" — ")[0] for ax in axes] == ["ant", "hopper"]
    assert "4 seeds" in axes[0].get_title() and "6,000 env steps" in axes[0].get_title()
    assert "SYNTHETIC" in fig._suptitle.get_text()
    for ax in axes:
        lines = {line.get_label(): line.get_color() for line in ax.get_lines()}
        assert lines == {plots.label(a): plots.color(a) for a in ALGORITHMS}
        texts = {t.get_text(): t.get_color() for t in ax.texts}
        assert {name: texts[name] for name in lines} == lines  # a direct label in the line's colour


def test_bands_are_the_bootstrap_of_the_seeds(synthetic):
    from apaa_jax.analysis import plots

    cells = results.load_results(synthetic)
    band = plots.curve_bands(cells[:1], "eval_return", n_boot=500, seed=3)[0]
    want = stats.bootstrap_ci(cells[0].eval_return, n_boot=500, rng=stats.make_rng(3, "ant", "apaa", "eval_return"))
    np.testing.assert_array_equal(band.estimate.mean, want.mean)
    np.testing.assert_array_equal(band.estimate.low, want.low)


def test_value_bias_figure_marks_zero_and_empty_panels(tmp_path):
    from apaa_jax.analysis import plots

    cells = results.synthetic_cells(envs=("hopper", "pendulum"), algos=("apaa", "sac"), evaluations=5)
    for c in cells:
        if c.env == "pendulum":
            c.value_bias[:] = np.nan  # pendulum never terminates: no evaluation step qualifies
    fig = plots.value_bias(cells)
    hopper, pendulum = [ax for ax in fig.axes if ax.get_visible()]
    for ax in (hopper, pendulum):
        assert any(np.all(np.asarray(line.get_ydata()) == 0) for line in ax.get_lines())  # the zero line
    assert len(hopper.get_lines()) == 3 and len(pendulum.get_lines()) == 1
    assert any("no evaluation step qualified" in t.get_text() for t in pendulum.texts)


def test_direct_labels_are_spread_apart():
    from apaa_jax.analysis.plots import _spread

    ys = [1.0, 1.01, 1.02, 5.0]
    placed = _spread(ys, 0.5)
    assert np.all(np.diff(np.sort(placed)) >= 0.5 - 1e-12)
    assert np.argsort(placed).tolist() == np.argsort(ys).tolist()
    assert _spread([0.0, 3.0], 1.0) == [0.0, 3.0]  # far enough apart: unmoved


def test_table_markdown_bolds_significant_differences():
    from apaa_jax.analysis import plots
    import types

    def cell(algo, value):
        return types.SimpleNamespace(env="hopper", algo=algo, env_steps=np.array([1, 2]),
                                     eval_return=np.full((6, 2), float(value)) + np.arange(6)[:, None])
    rows = stats.summary_table([cell("apaa", 100), cell("sac", 0), cell("td3", 100)])
    text = plots.table_markdown(rows)
    sac, td3 = [line for line in text.splitlines() if "| SAC |" in line or "| TD3 |" in line]
    assert sac.count("**+100 [") == 2 and "**" not in td3 and td3.count("+0 [") == 2


def test_core_modules_do_not_import_matplotlib():
    code = ("import sys, apaa_jax, apaa_jax.analysis.results, apaa_jax.analysis.stats, apaa_jax.analysis.plots; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    proc = subprocess.run([sys.executable, "-c", code], env=subprocess_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------- experiments/plot.py


def plot_cli(*args, timeout=180):
    return subprocess.run([sys.executable, str(REPO / "experiments" / "plot.py"), *map(str, args)],
                          env=subprocess_env(), capture_output=True, text=True, timeout=timeout)


def test_plot_cli_writes_every_figure_and_table(synthetic, tmp_path):
    proc = plot_cli(synthetic, "--out", tmp_path, "--boot", 2000)
    assert proc.returncode == 0, proc.stderr
    names = {"fig2_learning_curves", "fig3_apaa_vs_sac_t", "fig5_value_bias"}
    for name in names:
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (tmp_path / f"{name}.png").stat().st_size > 20_000
    fig3 = (tmp_path / "fig3_apaa_vs_sac_t.csv").read_text().splitlines()
    assert {line.split(",")[1] for line in fig3[1:]} == {"apaa", "sac_t"}
    table = (tmp_path / "table_returns.csv").read_text().splitlines()
    header, rows = table[0].split(","), [dict(zip(table[0].split(","), line.split(","))) for line in table[1:]]
    assert len(rows) == 12 and {"final", "final_low", "auc_significant", "auc_p_welch"} <= set(header)
    cells = {c.name: c for c in results.load_results(synthetic)}
    for row in rows:
        cell = cells[f"{row['env']}-{row['algo']}"]
        assert float(row["final"]) == pytest.approx(stats.final_return(cell.eval_return).mean(), rel=1e-5)
        assert float(row["auc"]) == pytest.approx(stats.normalised_auc(cell.env_steps, cell.eval_return).mean(),
                                                  rel=1e-5)
    assert "| hopper | APAA |" in (tmp_path / "table_returns.md").read_text()


@pytest.mark.parametrize("args, message", [
    (["{missing}"], "is not a directory"),
    (["{empty}"], "holds no results cells"),
    (["{empty}", "--level", "1.5"], "--level: must be in (0, 1)"),
    (["{empty}", "--boot", "0"], "--final-k, --boot, --band-boot and --smooth must be at least 1"),
])
def test_plot_cli_bad_input_exits_2_with_one_line(tmp_path, args, message):
    (tmp_path / "empty").mkdir()
    proc = plot_cli(*[a.format(missing=tmp_path / "missing", empty=tmp_path / "empty") for a in args])
    err = proc.stderr.strip()
    assert proc.returncode == 2 and err.startswith("error: ") and "\n" not in err and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"] and not any((tmp_path / "empty").iterdir())


def test_long_curves_are_smoothed_and_say_so(tmp_path):
    from apaa_jax.analysis import plots

    cells = results.synthetic_cells(envs=("hopper",), algos=("apaa", "sac_t"), seeds=3, evaluations=450)
    assert plots.auto_smoothing(cells) == 4  # about 100 points per curve
    band = plots.curve_bands(cells, n_boot=200)[0]
    want = stats.bootstrap_ci(stats.moving_average(cells[0].eval_return, 4), n_boot=200,
                              rng=stats.make_rng(0, "hopper", "apaa", "eval_return"))
    np.testing.assert_array_equal(band.estimate.mean, want.mean)
    assert "trailing mean over 4 evaluations" in plots.learning_curves(cells, n_boot=200)._suptitle.get_text()
    raw = plots.curve_bands(cells, smooth=1, n_boot=200)[0]
    np.testing.assert_allclose(raw.estimate.mean, cells[0].eval_return.mean(axis=0))
    plots.write_figures(cells, tmp_path, n_boot=200, band_boot=200)
    lines = (tmp_path / "fig3_apaa_vs_sac_t.csv").read_text().splitlines()
    assert lines[0] == "env,algo,field,env_steps,seeds,smooth,mean,low,high"
    assert {line.split(",")[5] for line in lines[1:]} == {"4"}


@pytest.mark.parametrize("grid", layout.grid_folders(REPO / "results"), ids=lambda folder: folder.name)
def test_committed_tables_regenerate_from_the_committed_results(grid, tmp_path):
    """docs/results.md quotes results/grids/<grid>/: one plot.py command on CPU rebuilds the same numbers."""
    proc = plot_cli(grid, "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("table_returns.md", "table_returns.csv", "fig2_learning_curves.csv", "fig5_value_bias.csv"):
        assert (tmp_path / name).read_text() == (grid / name).read_text(), name


def test_committed_protocol_comparison_regenerates_and_bad_input_exits_2_writing_nothing(tmp_path):
    """docs/results.md quotes results/grids/paper-hopper-2026-12-22/protocols_hopper.md: the command in its header rebuilds it."""
    script = REPO / "experiments" / "compare_protocols.py"
    paper, fast = (layout.grid_folder(REPO / "results", name) for name in ("paper-hopper-2026-12-22",
                                                                             "throughput-hopper-2026-12-22"))

    def run(*args):
        return subprocess.run([sys.executable, str(script), *args], env=subprocess_env(), capture_output=True,
                              text=True, timeout=180)

    proc = run("--env", "hopper", "--protocol", f"paper={paper}", "--protocol", f"throughput={fast}", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "protocols_hopper.md").read_text() == (paper / "protocols_hopper.md").read_text()
    bad = run("--env", "walker2d", "--protocol", f"paper={paper}", "--protocol", f"throughput={fast}",
              "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and bad.stderr.strip() == "error: protocol 'paper': no walker2d cell of apaa, sac_t"
    assert not (tmp_path / "bad").exists()
    one = run("--env", "hopper", "--protocol", f"paper={paper}")
    assert one.returncode == 2 and "--protocol: give at least two" in one.stderr


# --------------------------------------------------------------------------- time to return (apaa_jax.studies)


def test_time_to_return_plot_draws_each_run_as_steps_and_first_time_finds_the_first_hit(tmp_path):
    from apaa_jax.studies import time_to_return

    ours = [dict(wall_s=100.0, env_steps=131072, eval_return=300.0), dict(wall_s=150.0, env_steps=262144,
                                                                          eval_return=float("nan")),
            dict(wall_s=200.0, env_steps=393216, eval_return=1200.0), dict(wall_s=250.0, env_steps=524288,
                                                                           eval_return=900.0)]
    peer = [dict(wall_s=140.0, env_steps=0, eval_return=80.0), dict(wall_s=260.0, env_steps=510720,
                                                                     eval_return=2200.0)]
    assert time_to_return.first_time(ours, 1000) == 200.0  # the NaN evaluation is skipped, not a hit
    assert time_to_return.first_time(ours, 250) == 100.0 and time_to_return.first_time(ours, 5000) is None
    path = tmp_path / "ttr.json"
    path.write_text(json.dumps(dict(results=[dict(env="humanoid", run="apaa", points=ours),
                                             dict(env="humanoid", run="brax_sac", points=peer)])))
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "time_to_return.py"), "--plot", str(path),
                           "--thresholds", "1000"], env=subprocess_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert path.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    from apaa_jax.analysis import plots

    ax = plots.time_to_return_figure(json.loads(path.read_text())["results"], [1000]).axes[0]
    runs = [line for line in ax.get_lines() if line.get_linestyle() == "-"]
    assert [line.get_drawstyle() for line in runs] == ["steps-post", "steps-post"]
    np.testing.assert_array_equal(runs[0].get_xdata(), [100.0, 200.0, 250.0])  # finite evaluations only
    assert [line.get_color() for line in runs] == [plots.color("apaa"), plots.color("brax_sac")]
    assert {t.get_text() for t in ax.texts} == {"APAA", "Brax SAC"}


def test_time_to_return_plot_joins_runs_of_one_task_from_several_calls_and_refuses_a_run_found_twice(tmp_path):
    from apaa_jax.studies import time_to_return

    def call(name, *rows):
        path = tmp_path / name
        path.write_text(json.dumps(dict(results=[dict(env=env, run=run, points=[dict(wall_s=w, env_steps=0,
                                                                                    eval_return=r)])
                                                 for env, run, w, r in rows])))
        return path

    first = call("hopper_apaa_brax.json", ("hopper", "apaa", 10.0, 100.0), ("hopper", "brax_sac", 20.0, 200.0))
    second = call("both_sac.json", ("hopper", "sac", 30.0, 300.0), ("walker2d", "sac", 40.0, 400.0))
    joined = time_to_return.plot_results([first, second], ["hopper"])
    assert [(r["env"], r["run"]) for r in joined] == [("hopper", "apaa"), ("hopper", "brax_sac"), ("hopper", "sac")]
    assert len(time_to_return.plot_results([first, second], None)) == 4  # no --envs: every task drawn
    with pytest.raises(SystemExit, match="no runs of ant"):
        time_to_return.plot_results([first, second], ["hopper", "ant"])
    again = call("again.json", ("hopper", "sac", 50.0, 500.0))
    with pytest.raises(SystemExit, match="hopper sac is in both .*both_sac.json and .*again.json"):
        time_to_return.plot_results([first, second, again], ["hopper"])

    # A call with --set is another measurement: its runs are a variant, its Brax runs only by the one key they read.
    assert time_to_return.run_variant("brax_sac", ["start_pool=8", "ls_iterations=2"]) == "ls_iterations=2"
    # Our runs of another preset than the default are a variant too; rows that name none ran the fast preset.
    other = "throughput" if DEFAULT_PRESET == "fast" else "fast"
    assert time_to_return.run_variant("td3", ["n_step=1"], other) == f"preset={other} n_step=1"
    assert time_to_return.run_variant("td3", [], DEFAULT_PRESET) == ""
    assert time_to_return.run_variant("td3", [], None) == ("" if DEFAULT_PRESET == "fast" else "preset=fast")
    pooled = tmp_path / "pooled.json"
    pooled.write_text(json.dumps(dict(
        command=["experiments/time_to_return.py", "--runs", "sac", "brax_sac", "--set", "start_pool=8", "n_step=1",
                 "--out", "pooled.json"],
        results=[dict(env="hopper", run=run, points=[dict(wall_s=60.0, env_steps=0, eval_return=600.0)])
                 for run in ("sac", "brax_sac")])))
    with pytest.raises(SystemExit, match="hopper brax_sac is in both"):
        time_to_return.plot_results([first, second, pooled], ["hopper"])
    both = time_to_return.plot_results([second, pooled], ["hopper"])
    assert [(r["run"], r.get("variant", "")) for r in both] == [
        ("sac", ""), ("sac", "start_pool=8 n_step=1"), ("brax_sac", "")]
    from apaa_jax.analysis import plots

    ax = plots.time_to_return_figure(both, []).axes[0]
    assert [line.get_linestyle() for line in ax.get_lines()] == ["-", "--", "-"]
    assert [t.get_text() for t in ax.texts] == ["SAC", "SAC (start_pool=8 n_step=1)", "Brax SAC"]

    png = tmp_path / "ttr_hopper.png"
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "time_to_return.py"), "--plot", str(first),
                           str(second), "--envs", "hopper", "--png", str(png)], env=subprocess_env(),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not first.with_suffix(".png").exists()


def test_brax_eval_interval_maps_to_num_evals_and_keeps_the_notebooks_200_by_default():
    from apaa_jax.studies import time_to_return

    assert time_to_return.brax_num_evals(500_000) == 200  # Brax's notebooks: 200 evaluations over 100M steps
    n = time_to_return.brax_num_evals(100_000)
    # Brax trains ceil(num_timesteps / ((num_evals - 1) * 128)) actor steps of its 128 envs per epoch
    per_epoch = -(-time_to_return.BRAX_TIMESTEPS // ((n - 1) * 128)) * 128
    assert 100_000 <= per_epoch < 100_300
    with pytest.raises(SystemExit, match="--brax-eval-every"):
        time_to_return.brax_num_evals(0)


# --------------------------------------------------------------------------- a 10-seed grid, end to end


@pytest.fixture(scope="module")
def ten_seed_grid(tmp_path_factory) -> Path:
    """3 tasks × 5 algorithms × 10 seeds written with the results module; each algorithm at its own speed."""
    folder = tmp_path_factory.mktemp("ten-seed-grid")
    cells = results.synthetic_cells(envs=("hopper", "walker2d", "halfcheetah"),
                                    algos=("apaa", "sac", "sac_t", "td3", "ddpg"), seeds=10, evaluations=24)
    for i, cell in enumerate(cells):
        cell.wall_s = cell.wall_s * (1.0 + 0.25 * (i % 5))  # APAA fastest: matched wall-clock cuts the others
        results.write_cell(cell, folder)
    return folder


def test_a_ten_seed_grid_turns_into_every_table_and_figure(ten_seed_grid, tmp_path):
    proc = plot_cli(ten_seed_grid, "--out", tmp_path, "--boot", 500, "--band-boot", 200, timeout=600)
    assert proc.returncode == 0, proc.stderr
    for name in ("fig2_learning_curves", "fig3_apaa_vs_sac_t", "fig5_value_bias", "fig5_value_bias_soft",
                 "fig_profiles", "fig_mechanism"):
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    cells = {c.name: c for c in results.load_results(ten_seed_grid)}
    iqm = (tmp_path / "table_iqm.csv").read_text().splitlines()
    rows = [dict(zip(iqm[0].split(","), line.split(","))) for line in iqm[1:]]
    assert len(rows) == 2 * 15 and {r["clock"] for r in rows} == {"env_steps", "wall_s"}
    for row in rows:
        cell = cells[f"{row['env']}-{row['algo']}"]
        keep = getattr(cell, row["clock"]) <= float(row["budget"])
        assert int(row["evaluations"]) == keep.sum()
        assert float(row["final_iqm"]) == pytest.approx(stats.iqm(stats.final_return(cell.eval_return[:, keep])),
                                                        rel=1e-5)
    slow = [r for r in rows if r["clock"] == "wall_s" and r["algo"] == "ddpg"]
    assert all(int(r["evaluations"]) < 24 for r in slow)  # the slowest is cut at the fastest's last second
    for env in ("hopper", "walker2d", "halfcheetah"):  # Holm over the four baselines of each env
        family = [r for r in rows if r["env"] == env and r["clock"] == "env_steps" and r["algo"] != "apaa"]
        np.testing.assert_allclose([float(r["final_p_holm"]) for r in family],
                                   stats.holm([float(r["final_p"]) for r in family]), rtol=1e-5)
    text = (tmp_path / "table_iqm.md").read_text()
    assert "### At matched env steps" in text and "### At matched wall-clock" in text and "Holm" in text
    assert "| walker2d | SAC-t | 10 |" in text
    profile = (tmp_path / "fig_profiles.csv").read_text().splitlines()
    prows = [dict(zip(profile[0].split(","), line.split(","))) for line in profile[1:]]
    assert {(r["clock"], r["metric"]) for r in prows} == {(c, m) for c in stats.CLOCKS for m in ("final", "auc")}
    assert {r["algo"] for r in prows} == {"apaa", "sac", "sac_t", "td3", "ddpg"} and {r["envs"] for r in prows} == {"3"}
    at_zero = [float(r["fraction"]) for r in prows if float(r["tau"]) == 0.0 and r["metric"] == "final"]
    assert all(0.0 <= f <= 1.0 for f in at_zero)
    soft = (tmp_path / "fig5_value_bias_soft.csv").read_text().splitlines()
    assert {line.split(",")[2] for line in soft[1:]} == {"value_bias_soft"}


def test_mechanism_figure_draws_a_line_per_seed_and_their_mean(ten_seed_grid):
    from apaa_jax.analysis import plots

    cells = results.load_results(ten_seed_grid)
    fig = plots.mechanism(cells)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    columns = len(plots.MECHANISM_METRICS) + 2  # and the hard and soft value bias
    assert len(axes) == 3 * columns
    gate, apaa = axes[0], next(c for c in cells if c.algo == "apaa")  # the first env's row
    assert gate.get_title() == f"{apaa.env}: Γ(s), batch mean" and len(gate.get_lines()) == 10 + 1 + 1  # seeds, mean, ½
    np.testing.assert_allclose(gate.get_lines()[10].get_ydata(), apaa.metrics["gate"].mean(axis=0))
    empty = plots.mechanism([c for c in cells if c.algo == "sac"])
    assert any("no APAA cell holds its update metrics" in t.get_text() for ax in empty.axes for t in ax.texts)


def test_iqm_markdown_bolds_what_survives_holm():
    from apaa_jax.analysis import plots
    import types

    def cell(algo, value):
        return types.SimpleNamespace(env="hopper", algo=algo, env_steps=np.array([1, 2]), wall_s=np.array([1.0, 2.0]),
                                     eval_return=np.full((10, 2), float(value)) + np.arange(10)[:, None])
    tables = {"env_steps": stats.iqm_table([cell("apaa", 100), cell("sac", 0), cell("td3", 100)], n_boot=200)}
    text = plots.iqm_markdown(tables)
    sac, td3 = [line for line in text.splitlines() if "| SAC |" in line or "| TD3 |" in line]
    assert sac.count("**+100 [") == 2 and "**" not in td3 and "p=1" in td3


def test_time_to_return_seed_summary_gives_each_thresholds_median_range_and_seeds_that_reached_it():
    from apaa_jax.studies import time_to_return

    def row(seed, best, t1000, t4000):
        return dict(env="hopper", run="apaa", seed=seed, best_return=best, time_to={"1000.0": t1000, "4000.0": t4000})

    rows = [row(0, 3000.0, 60.0, None), row(1, 4500.0, 90.0, 200.0), row(2, 4100.0, 75.0, 250.0)]
    (entry,) = time_to_return.seed_summary(rows, [1000.0, 4000.0])
    assert entry["seeds"] == 3 and entry["best_return_median"] == 4100.0
    assert (entry["best_return_min"], entry["best_return_max"]) == (3000.0, 4500.0)
    assert entry["time_to"]["1000.0"] == dict(median=75.0, min=60.0, max=90.0, reached="3/3")
    assert entry["time_to"]["4000.0"] == dict(median=225.0, min=200.0, max=250.0, reached="2/3")
    table = time_to_return.summary_markdown([entry], [1000.0, 4000.0])
    assert "| hopper | apaa | 3 | 75 s [60, 90] (3/3) | 225 s [200, 250] (2/3) | 4,100 [3,000, 4,500] |" in table
