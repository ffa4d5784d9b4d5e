"""Compact results of training runs: read a run directory into per-seed curves, write and read them.

One *cell* is one (env, algo) run with all its seeds. Its results are two files in a folder of
cells (e.g. ``results/grids/<grid name>/``; ``apaa_jax.analysis.layout`` says where what lies):

* ``<env>-<algo>.json``: ``env``, ``algo``, ``seeds`` (the seed of each row), ``env_steps``
  ``[E]``, ``eval_return``, ``value_bias`` and ``value_bias_soft`` ``[seeds][E]`` (null = no step
  qualified for the bias, docs/algorithm.md#value-bias; ``value_bias_soft`` all null where the run's
  metrics rows hold none), ``metrics`` (every per-seed metric of the algorithm's update, ``{name: [seeds][E]}``, the
  epoch means of ``metrics.jsonl``'s ``per_seed``), ``buffer_bias`` (the buffer-state value bias of runs
  that measured it, each of its figures ``{name: [seeds][E]}``: ``q``, ``return``, ``bias`` ...;
  docs/algorithm.md#value-bias; absent or empty otherwise), ``wall_s`` ``[E]`` (wall-clock seconds of
  the run at each evaluation), ``env_steps_per_s`` ``[E]`` (the learner's env steps/s per seed over the
  epoch's training time, evaluations and compiles left out; null where not logged),
  ``total_steps`` (the env steps per seed the run is to reach) and ``finished``, the run's
  full ``config``, the package ``versions``, the ``git`` commit of the code, the ``device``;
* ``<env>-<algo>.csv``: the same curves as a tidy table, one row per (seed, evaluation).

Numbers are kept to 6 significant digits. ``load_results(folder)`` reads every cell of a
folder; ``apaa_jax.analysis.stats`` and ``apaa_jax.analysis.plots`` take what it returns.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from apaa_jax.analysis import layout
from apaa_jax.runs import atomic_write, rundir

__all__ = ["CellResult", "FORMAT", "read_run_curves", "final_env_steps", "export_run", "write_cell",
           "read_cell", "load_results", "cell_path", "write_csv", "package_versions", "git_info", "code_git",
           "synthetic_cells", "write_synthetic_results", "newest_grid", "find_results", "overview", "device_name",
           "order_key", "curves_from_metrics"]

FORMAT = 1
KIND = "apaa_jax.cell"
_PACKAGES = ("apaa_jax", "jax", "jaxlib", "flax", "optax", "chex", "brax", "mujoco", "mujoco-mjx",
             "orbax-checkpoint", "numpy")


@dataclasses.dataclass
class CellResult:
    """The curves of one (env, algo) run over its seeds; arrays are ``[seeds, evaluations]``."""

    env: str
    algo: str
    seeds: list[int]
    env_steps: np.ndarray  # [E] env steps per seed at each evaluation
    eval_return: np.ndarray  # [S, E] mean undiscounted evaluation return
    value_bias: np.ndarray  # [S, E] mean Q − discounted return-to-go; NaN where no step qualified
    wall_s: np.ndarray  # [E] wall-clock seconds of the run at each evaluation
    total_steps: int  # env steps per seed the run is to reach
    config: dict[str, Any]
    versions: dict[str, Any] = dataclasses.field(default_factory=dict)
    git: dict[str, Any] | None = None
    device: str = ""
    grid: str = ""
    synthetic: bool = False  # made up by ``synthetic_cells`` (tests, the notebook's tiny mode)
    value_bias_soft: np.ndarray | None = None  # [S, E] mean Q − soft return-to-go; None: all NaN (not logged)
    metrics: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # update metrics per seed, each [S, E]
    # the buffer-state value bias's figures per seed (q, return, bias, ...), each [S, E]; empty: not measured
    buffer_bias: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    env_steps_per_s: np.ndarray | None = None  # [E] training env steps/s per seed of each epoch; None: all NaN

    def __post_init__(self):
        if self.value_bias_soft is None:
            self.value_bias_soft = np.full(np.shape(self.eval_return), math.nan)
        if self.env_steps_per_s is None:
            self.env_steps_per_s = np.full(len(self.env_steps), math.nan)

    @property
    def name(self) -> str:
        return f"{self.env}-{self.algo}"

    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    @property
    def finished(self) -> bool:
        return bool(len(self.env_steps)) and int(self.env_steps[-1]) >= self.total_steps


# --------------------------------------------------------------------------- run directories


def final_env_steps(cfg: Any) -> int:
    """The env steps per seed a run of ``cfg`` (a ``TrainConfig``) ends at: total_steps rounded up
    to whole evaluation periods."""
    return cfg.num_epochs * cfg.steps_per_epoch


def _per_seed(rows: Sequence[Mapping[str, Any]], key: str, num_seeds: int) -> np.ndarray:
    """``[seeds, evaluations]`` of a per-seed list field of the rows, null (or a row without it) → NaN."""
    table = [[math.nan if v is None else float(v) for v in row.get(key) or [None] * num_seeds] for row in rows]
    return np.asarray(table, dtype=float).reshape(len(rows), num_seeds).T


def _nested_per_seed(rows: Sequence[Mapping[str, Any]], key: str, num_seeds: int) -> dict[str, np.ndarray]:
    """Every per-seed list under the rows' ``key`` (``per_seed``: the algorithm's update metrics;
    ``buffer_bias``: the buffer-state bias's figures) as ``[seeds, evaluations]``; NaN in a row without it."""
    nested = [row.get(key) or {} for row in rows]
    names = dict.fromkeys(name for seeds in nested for name in seeds)
    return {name: _per_seed(nested, name, num_seeds) for name in names}


def _per_row(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    """``[evaluations]`` of a scalar field of the rows, null (or a row without it) → NaN."""
    return np.asarray([math.nan if row.get(key) is None else row[key] for row in rows], dtype=float)


def read_run_curves(run_dir: Path | str) -> CellResult:
    """A run directory's ``config.yaml`` and ``metrics.jsonl`` (a torn last line left out) as a ``CellResult``:
    its curves, no versions yet. ConfigError (a ValueError) if it holds no config.yaml. Reads no checkpoint
    (``apaa_jax.evaluate.load_trained_agents`` loads the trained agents)."""
    return curves_from_metrics(rundir.read_config(run_dir, key="run_dir"), rundir.read_metrics(run_dir))


def curves_from_metrics(config: dict[str, Any], rows: Sequence[Mapping[str, Any]]) -> CellResult:
    """A run's config (as ``config.yaml`` holds it) and its ``metrics.jsonl`` rows as a ``CellResult``."""
    from apaa_jax.config import config_from_dict

    cfg = config_from_dict(config)
    return CellResult(
        env=cfg.env, algo=cfg.algo, seeds=[cfg.seed + i for i in range(cfg.num_seeds)],
        env_steps=np.asarray([row["env_steps"] for row in rows], dtype=np.int64),
        eval_return=_per_seed(rows, "eval_return", cfg.num_seeds),
        value_bias=_per_seed(rows, "value_bias", cfg.num_seeds),
        wall_s=_per_row(rows, "wall_s"), env_steps_per_s=_per_row(rows, "env_steps_per_s"),
        total_steps=final_env_steps(cfg), config=config,
        value_bias_soft=_per_seed(rows, "value_bias_soft", cfg.num_seeds),
        metrics=_nested_per_seed(rows, "per_seed", cfg.num_seeds),
        buffer_bias=_nested_per_seed(rows, "buffer_bias", cfg.num_seeds))


def portable_config(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` as a results file keeps it: the run directory (and a resumed one) by its name
    alone, since where it lay is the machine's, not the result's."""
    return {**config, **{key: Path(value).name for key in ("run_dir", "resume") if (value := config.get(key))}}


def export_run(run_dir: Path | str, results_dir: Path | str, *, grid: str = "", device: str = "") -> CellResult:
    """Read a run directory and write its results (JSON and CSV) into ``results_dir``, stamped with
    the package versions and the git commit of this code."""
    cell = read_run_curves(run_dir)
    cell = dataclasses.replace(cell, config=portable_config(cell.config), versions=package_versions(),
                               git=code_git(), device=device, grid=grid)
    write_cell(cell, results_dir)
    return cell


# --------------------------------------------------------------------------- the results files


def _num(x: float) -> float | None:
    """6 significant digits; NaN → None (JSON null)."""
    return float(f"{x:.6g}") if math.isfinite(x) else None


def _matrix(a: np.ndarray) -> list[list[float | None]]:
    return [[_num(float(v)) for v in row] for row in np.asarray(a)]


def cell_path(results_dir: Path | str, env: str, algo: str, suffix: str = ".json") -> Path:
    return Path(results_dir) / f"{env}-{algo}{suffix}"


def _json_lines(data: Mapping[str, Any]) -> str:
    """A JSON object with one top-level key per line and each value on its line (small diffs, short files)."""
    body = ",\n".join(f" {json.dumps(key)}: {json.dumps(value, allow_nan=False)}" for key, value in data.items())
    return "{\n" + body + "\n}\n"


def write_cell(cell: CellResult, results_dir: Path | str) -> Path:
    """Write ``<env>-<algo>.json`` and ``<env>-<algo>.csv`` into ``results_dir``; returns the JSON's path."""
    if len(cell.env_steps) == 0:
        raise ValueError(f"{cell.name}: no evaluation to write")
    data = dict(
        format=FORMAT, kind=KIND, grid=cell.grid, env=cell.env, algo=cell.algo, seeds=list(cell.seeds),
        total_steps=int(cell.total_steps), finished=cell.finished,
        env_steps=[int(s) for s in cell.env_steps], eval_return=_matrix(cell.eval_return),
        value_bias=_matrix(cell.value_bias), value_bias_soft=_matrix(cell.value_bias_soft),
        metrics={name: _matrix(values) for name, values in cell.metrics.items()},
        buffer_bias={name: _matrix(values) for name, values in cell.buffer_bias.items()},
        wall_s=[_num(float(w)) for w in cell.wall_s], env_steps_per_s=[_num(float(v)) for v in cell.env_steps_per_s],
        config=cell.config, versions=cell.versions, git=cell.git, device=cell.device, synthetic=cell.synthetic,
        exported_at=time.strftime("%Y-%m-%d %H:%M:%S"))
    path = cell_path(results_dir, cell.env, cell.algo)
    atomic_write.write_text(path, _json_lines(data))
    rows = [dict(env=cell.env, algo=cell.algo, seed=seed, env_steps=int(step), eval_return=cell.eval_return[i, j],
                 value_bias=cell.value_bias[i, j], value_bias_soft=cell.value_bias_soft[i, j])
            for i, seed in enumerate(cell.seeds) for j, step in enumerate(cell.env_steps)]
    write_csv(cell_path(results_dir, cell.env, cell.algo, ".csv"), rows)
    return path


def _array(table: Any) -> np.ndarray:
    return np.asarray([[math.nan if v is None else v for v in row] for row in table], dtype=float)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err})") from None


def _is_cell(data: Any) -> bool:
    return isinstance(data, dict) and data.get("kind") == KIND


def read_cell(path: Path | str) -> CellResult:
    """One ``<env>-<algo>.json`` back as a ``CellResult``; ValueError if it is not a (readable) cell file."""
    path = Path(path)
    data = _read_json(path)
    if not _is_cell(data):
        raise ValueError(f"{path} is not a results cell (no kind={KIND!r})")
    return _cell_from_data(data, path)


def _cell_from_data(data: Mapping[str, Any], path: Path) -> CellResult:
    if data.get("format") != FORMAT:
        raise ValueError(f"{path}: results format {data.get('format')!r}; this code reads format {FORMAT}")
    try:
        seeds, steps = list(data["seeds"]), len(data["env_steps"])

        def matrix(table):
            return _array(table).reshape(len(seeds), steps)
        return CellResult(
            env=data["env"], algo=data["algo"], seeds=seeds,
            env_steps=np.asarray(data["env_steps"], dtype=np.int64),
            eval_return=matrix(data["eval_return"]),
            value_bias=matrix(data["value_bias"]),
            value_bias_soft=matrix(data["value_bias_soft"]) if "value_bias_soft" in data else None,
            metrics={name: matrix(table) for name, table in (data.get("metrics") or {}).items()},
            buffer_bias={name: matrix(table) for name, table in (data.get("buffer_bias") or {}).items()},
            wall_s=np.asarray([math.nan if w is None else w for w in data["wall_s"]], dtype=float),
            env_steps_per_s=(np.asarray([math.nan if v is None else v for v in data["env_steps_per_s"]], dtype=float)
                             if "env_steps_per_s" in data else None),
            total_steps=int(data["total_steps"]), config=data["config"], versions=data.get("versions") or {},
            git=data.get("git"), device=data.get("device", ""), grid=data.get("grid", ""),
            synthetic=bool(data.get("synthetic", False)))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: damaged results cell ({type(err).__name__}: {err})") from None


def order_key(env: str, algo: str) -> tuple:
    """The sort key of (env, algo): envs and algorithms in their registries' order (unknown names after, by name)."""
    from apaa_jax.agents import ALGORITHMS
    from apaa_jax.envs import ENV_NAMES

    def rank(name, names):
        return (names.index(name), "") if name in names else (len(names), name)
    return rank(env, ENV_NAMES), rank(algo, ALGORITHMS)


def _order(cell: CellResult) -> tuple:
    return order_key(cell.env, cell.algo)


def load_results(results_dir: Path | str) -> list[CellResult]:
    """Every cell of a results folder, in env then algorithm order; FileNotFoundError if it has none."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise FileNotFoundError(f"{results_dir} is not a directory")
    cells = []
    for path in sorted(results_dir.glob("*.json")):
        data = _read_json(path)
        if _is_cell(data):  # other JSON files (grid.json) may live beside the cells
            cells.append(_cell_from_data(data, path))
    if not cells:
        raise FileNotFoundError(f"{results_dir} holds no results cells (<env>-<algo>.json)")
    return sorted(cells, key=_order)


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else f"{float(v):.6g}"
    return v


def write_csv(path: Path | str, rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> Path:
    """A CSV with a header row (the first row's keys unless ``columns``); None and NaN → empty."""
    columns = list(columns or (rows[0].keys() if rows else []))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_csv_value(row.get(c)) for c in columns])
    atomic_write.write_text(path, buf.getvalue())
    return Path(path)


# --------------------------------------------------------------------------- provenance


def package_versions() -> dict[str, str | None]:
    """Python's and the installed versions of the packages that shape a run (None if absent)."""
    versions: dict[str, str | None] = {"python": sys.version.split()[0]}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def device_name() -> str:
    """The first device and the count, e.g. ``gpu:NVIDIA H100 80GB HBM3 x1`` (``cpu x1`` on a CPU)."""
    import jax

    d = jax.devices()[0]
    kind = d.platform if d.device_kind.lower() == d.platform else f"{d.platform}:{d.device_kind}"
    return f"{kind} x{jax.device_count()}"


def git_info(path: Path | str) -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the git checkout holding ``path``; None outside one (read-only)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True, check=True,
                              timeout=20).stdout.strip()
    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return dict(commit=commit, dirty=dirty)


def code_git() -> dict[str, Any] | None:
    """``git_info`` of the checkout this package's code lies in: the commit a result records as its ``git``
    (a cell, a benchmark's JSON)."""
    return git_info(Path(__file__).parent)


# --------------------------------------------------------------------------- synthetic results and lookup


def synthetic_cells(envs: Sequence[str] = ("hopper", "walker2d"), algos: Sequence[str] | None = None, *,
                    seeds: int = 5, evaluations: int = 20, eval_every: int = 500, seed: int = 0) -> list[CellResult]:
    """Made-up cells (``synthetic=True``, grid "synthetic") for tests and the notebook's tiny mode:
    returns rising to an algorithm-specific level with seed noise, value biases (and the buffer-state
    bias's Q estimate over its true Q) decaying from an algorithm-specific offset. They show how the
    figures look, not any result."""
    from apaa_jax.agents import ALGORITHMS

    algos = tuple(algos or ALGORITHMS)
    rng = np.random.default_rng(seed)
    extra = np.random.default_rng([seed, 1])  # the soft bias and the update metrics, apart from the curves' draws
    made = np.random.default_rng([seed, 2])  # the buffer-state bias, apart from both
    steps = eval_every * np.arange(1, evaluations + 1)
    progress = steps / steps[-1]
    cells = []
    for env in envs:
        for i, algo in enumerate(algos):
            level = 1000.0 * (1.0 + 0.5 * (len(algos) - i) / len(algos))
            returns = level * (1 - np.exp(-3 * progress)) + rng.normal(0, 100, (seeds, evaluations))
            bias = (40.0 * (i - len(algos) / 2)) * np.exp(-2 * progress) + rng.normal(0, 5, (seeds, evaluations))
            bias[:, 0] = math.nan  # as when no step of the first evaluation qualifies
            entropy = 0.0 if algo in ("ddpg", "td3") else 30.0  # the deterministic learners have no soft return
            gap = extra.normal(0, 2, (seeds, 1)) * (1 - np.exp(-3 * progress)) + extra.normal(0, 0.5, (seeds, evaluations))
            metrics = dict(critic_gap=gap, q=returns / 10 + bias)
            if algo == "apaa":
                gate = 1 / (1 + np.exp(-gap))
                metrics.update(gate=gate, lam=0.5 * np.exp(-progress) + extra.normal(0, 0.02, gap.shape),
                               k=np.broadcast_to(1 - 0.9995 ** (steps * 0.5), gap.shape).copy(),
                               larger_critic_weight=np.where(gap > 0, gate, 1 - gate),
                               q_above_min=gate * gap - np.minimum(gap, 0.0))
            q_true = 0.1 * returns + made.normal(0, 3, (seeds, evaluations))
            q_est = q_true + 40.0 * (i - len(algos) / 2) * np.exp(-2 * progress) + made.normal(0, 3, q_true.shape)
            buffer = {"states": np.full(q_true.shape, 1000.0), "q": q_est, "return": q_true, "bias": q_est - q_true}
            if entropy:  # a stochastic policy's sample scores a little less than its mean
                buffer.update(return_sampled=q_true - 5.0, bias_sampled=q_est - q_true + 5.0)
            cells.append(CellResult(
                env=env, algo=algo, seeds=list(range(seeds)), env_steps=steps.astype(np.int64), eval_return=returns,
                value_bias=bias, wall_s=progress * 60.0, total_steps=int(steps[-1]),
                config=dict(env=env, algo=algo, num_seeds=seeds, eval_every=eval_every, synthetic=True),
                versions=package_versions(), grid="synthetic", synthetic=True, value_bias_soft=bias - entropy,
                metrics=metrics, buffer_bias=buffer))
    return cells


def write_synthetic_results(results_dir: Path | str, **kwargs: Any) -> Path:
    """Write ``synthetic_cells(**kwargs)`` into ``results_dir`` (created); returns it."""
    results_dir = Path(results_dir)
    for cell in synthetic_cells(**kwargs):
        write_cell(cell, results_dir)
    return results_dir


def newest_grid(root: Path | str) -> Path:
    """The grid under the results folder ``root`` (``layout.grid_folders``) whose newest results cell is the
    newest (ties: the last by name)."""
    candidates = []
    for folder in layout.grid_folders(root):
        stamps = [p.stat().st_mtime for p in folder.glob("*-*.json")]
        if stamps:
            candidates.append((max(stamps), folder.name, folder))
    if not candidates:
        raise FileNotFoundError(f"no grid under {root}; run experiments/run_grid.py or set APAA_RESULTS")
    return max(candidates)[2]


def find_results(root: Path | str, environ: Mapping[str, str] | None = None) -> Path:
    """The results folder the notebooks show: ``$APAA_RESULTS`` if set; else, with
    ``APAA_NOTEBOOK_TINY=1``, a fresh synthetic folder in a temporary directory; else the newest
    grid under the results folder ``root``."""
    environ = os.environ if environ is None else environ
    if environ.get("APAA_RESULTS"):
        return Path(environ["APAA_RESULTS"])
    if environ.get("APAA_NOTEBOOK_TINY") == "1":
        folder = Path(tempfile.mkdtemp(prefix="apaa-synthetic-results-"))
        return write_synthetic_results(folder, seeds=3, evaluations=8)
    return newest_grid(root)


def overview(cells: Iterable[CellResult]) -> str:
    """One line per cell: name, seeds, env steps reached of the total, evaluations, wall time."""
    lines = []
    for c in cells:
        wall = float(np.nanmax(c.wall_s)) if np.isfinite(c.wall_s).any() else math.nan
        tag = "" if c.finished else "  (unfinished)"
        tag += "  SYNTHETIC" if c.synthetic else ""
        lines.append(f"{c.name:<24} {c.num_seeds:>3} seeds  {int(c.env_steps[-1]):>10,}/{c.total_steps:,} steps  "
                     f"{len(c.env_steps):>5} evaluations  {wall:>8.0f} s{tag}")
    return "\n".join(lines)
