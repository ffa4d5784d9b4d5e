"""The answer's protocol: each task's regime chosen by a pilot on the reference algorithm, then five
algorithms × 10 seeds trained on it, every piece shaped to fit GPU commands of a few minutes.

**The pilot** (per task): the reference algorithm SAC-t (``REFERENCE``) and APAA, ``PILOT_SEEDS``
seeds each, trained as one program (a cohort) under each candidate regime (``REGIMES``: a preset
each), every regime a fresh process given the same wall-clock from its launch (``PILOT_BUDGET_S``,
compiles included), all on one card. A regime's runs (an *arm*) may come from a command of their
own: an arm already in the results with the same budget, algorithms, seeds and ``--set`` is kept
(``pilot_arm``), and the table is made once every arm is there. Each seed scores its last evaluation at or before the budget; the regime whose
SAC-t IQM of those scores is highest wins (``pilot_winner``). The winner is chosen on the reference
algorithm, not on APAA, so the task's default is not tuned for the algorithm under test, and it
becomes the task's default preset (``apaa_jax.config``), the same keys for every algorithm.

**The grid** (per task): ``ALGOS`` × ``GRID_SEEDS`` seeds on the task's default, all cells as one
cohort, in at most ``MAX_CALLS`` commands that continue each other from checkpoints on one machine.
It stops once SAC-t's curve has flattened (``flattened``: the IQM over seeds of its last
``FLAT_EVALS`` evaluations each within ``FLAT_TOLERANCE`` of its best) or the commands are used.

Everything lands under a results folder (``results/`` in the repository; ``apaa_jax.analysis.layout``) as
compact files:

* ``pilot/<task>/<regime>/<task>-<algo>.json|.csv``: the pilot's cells (``apaa_jax.analysis.results``), and
  ``launch.json`` beside them: each evaluation's time from the arm's launch, its budget and ``--set``;
* ``pilot/<task>/pilot.json``: per regime and algorithm the scores at the budget (``pilot_rows``),
  each cell's evaluation times from its launch, the winner, the card;
* ``answer/<task>/<task>-<algo>.json|.csv``: the grid's cells;
* ``answer/<task>/task.json``: the protocol (preset, keys, seeds), the commands it took, why it
  stopped (``status``), and the untrained return of each cell's initial policies.

``apaa_jax.studies.answer`` runs the protocol (the pilot's arms, the grid's commands) and
``experiments/answer.py`` is its command (``--status``, ``--next``, ``--report``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from apaa_jax.analysis import layout, stats
from apaa_jax.runs import atomic_write
from apaa_jax.analysis.layout import answer_folder, pilot_folder
from apaa_jax.analysis.results import CellResult, load_results

__all__ = ["TASKS", "ALGOS", "REFERENCE", "PILOT_ALGOS", "PILOT_SEEDS", "PILOT_BUDGET_S", "REGIMES",
           "GRID_SEEDS", "MAX_CALLS", "FLAT_TOLERANCE", "FLAT_EVALS", "MIN_EVALS", "PILOT_EVAL_EVERY",
           "GRID_EVAL_EVERY", "pilot_folder", "answer_folder", "score_at_budget", "pilot_rows", "pilot_winner",
           "iqm_curve", "flattened", "read_json", "write_json", "task_status", "pilot_done", "pilot_arm",
           "grid_done", "STATUS_DONE"]

TASKS = ("hopper", "humanoid", "walker2d", "halfcheetah", "ant")  # the order the answer is made in
ALGOS = ("apaa", "sac", "sac_t", "td3", "ddpg")
REFERENCE = "sac_t"  # the algorithm the pilot chooses on
PILOT_ALGOS = (REFERENCE, "apaa")
PILOT_SEEDS = 3
PILOT_BUDGET_S = 200.0  # seconds from each regime's launch, compiles included
REGIMES = ("fast", "throughput")
GRID_SEEDS = 10
MAX_CALLS = 2  # commands of at most ~9 minutes each, back to back on one machine
FLAT_TOLERANCE = 0.05
FLAT_EVALS = 3
MIN_EVALS = 5  # fewer evaluations than this never count as flattened
# Evaluation periods (env steps per seed): frequent enough for a curve inside one command, sparse enough that
# evaluation (10 episodes of 1,000 steps per seed, each cell in turn) stays a small part of an epoch. An epoch
# is one evaluation period and a command stops before an epoch that would not fit, so the period also bounds the
# time a command leaves unused: hopper's 50 cells at ``fast`` took ~42 s an epoch of 16,384 env steps per seed on
# an H100, its five evaluations included (results/answer/hopper).
PILOT_EVAL_EVERY = {"fast": 131072, "throughput": 262144}
GRID_EVAL_EVERY = {"fast": 16384, "throughput": 262144}
# Why a task's grid stopped; each is final except "unfinished".
STATUS_DONE = {"flattened": "SAC-t's curve flattened", "calls": f"its {MAX_CALLS} commands were used",
               "finished": "every cell reached total_steps"}


def read_json(path: Path | str) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None if there is no such file."""
    path = Path(path)
    return json.loads(path.read_text()) if path.is_file() else None


def write_json(path: Path | str, data: Mapping[str, Any]) -> Path:
    """Write ``data`` as indented JSON, atomically (a reader sees the old file or the new one)."""
    return atomic_write.write_text(path, json.dumps(data, indent=1, sort_keys=True) + "\n")


# --------------------------------------------------------------------------- the pilot


def score_at_budget(cell: CellResult, launch_wall_s: Sequence[float], budget_s: float) -> tuple[np.ndarray, int]:
    """Each seed's return at its last evaluation at or before ``budget_s`` seconds from launch
    (``launch_wall_s`` [E]: each evaluation's time from the process's launch), and the env steps per
    seed there; NaN and 0 if no evaluation came in time."""
    inside = [i for i, t in enumerate(launch_wall_s) if t <= budget_s]
    if not inside:
        return np.full(cell.num_seeds, math.nan), 0
    last = inside[-1]
    return np.asarray(cell.eval_return[:, last], dtype=float), int(cell.env_steps[last])


def _figure(x: float) -> float | None:
    return float(f"{x:.6g}") if math.isfinite(x) else None


def pilot_rows(cells: Mapping[str, Sequence[CellResult]], launch_walls: Mapping[str, Mapping[str, Sequence[float]]],
               budget_s: float) -> list[dict[str, Any]]:
    """One row per (regime, algorithm): the IQM over seeds of the scores at the budget
    (``score_at_budget``), their range, the env steps per seed reached, the number of evaluations
    inside the budget and the first one's time from launch. ``cells[regime]`` are the regime's
    cells, ``launch_walls[regime][algo]`` their evaluation times from launch."""
    rows = []
    for regime, regime_cells in cells.items():
        for cell in regime_cells:
            walls = list(launch_walls[regime][cell.algo])
            scores, steps = score_at_budget(cell, walls, budget_s)
            finite = scores[np.isfinite(scores)]
            inside = [t for t in walls if t <= budget_s]
            rows.append(dict(
                regime=regime, algo=cell.algo, seeds=cell.num_seeds,
                iqm=_figure(float(stats.iqm(finite))) if finite.size else None,
                min=_figure(float(finite.min())) if finite.size else None,
                max=_figure(float(finite.max())) if finite.size else None,
                scores=[_figure(float(s)) for s in scores],
                env_steps=steps, evaluations=len(inside),
                first_evaluation_s=_figure(inside[0]) if inside else None))
    return rows


def pilot_winner(rows: Iterable[Mapping[str, Any]], reference: str = REFERENCE) -> str:
    """The regime whose ``reference`` row has the highest IQM at the budget (ties: the first listed);
    ValueError if no regime's reference row has one."""
    scored = [(row["iqm"], -i, row["regime"]) for i, row in enumerate(rows)
              if row["algo"] == reference and row["iqm"] is not None]
    if not scored:
        raise ValueError(f"the pilot has no evaluation of {reference} inside its budget in any regime")
    return max(scored)[2]


# --------------------------------------------------------------------------- the grid


def iqm_curve(eval_return: Any) -> np.ndarray:
    """The IQM over seeds of a cell's evaluation returns ``[seeds, evaluations]``, per evaluation [E]."""
    eval_return = np.asarray(eval_return, dtype=float)
    return np.asarray([stats.iqm(eval_return[:, e]) for e in range(eval_return.shape[1])], dtype=float)


def flattened(curve: Any, *, tolerance: float = FLAT_TOLERANCE, last: int = FLAT_EVALS,
              min_evals: int = MIN_EVALS) -> bool:
    """Has a curve of IQMs (``iqm_curve``) flattened: its last ``last`` values each within
    ``tolerance`` × |best| of its best, with at least ``min_evals`` evaluations?"""
    curve = np.asarray(curve, dtype=float)
    if len(curve) < max(min_evals, last) or not np.isfinite(curve).all():
        return False
    best = float(np.max(curve))
    return bool(np.all(np.abs(curve[-last:] - best) <= tolerance * abs(best)))


# --------------------------------------------------------------------------- what is done


def pilot_done(roots: Sequence[Path | str], task: str) -> dict[str, Any] | None:
    """The task's ``pilot.json`` from the first of ``roots`` that holds one, else None."""
    for root in roots:
        if (data := read_json(pilot_folder(root, task) / "pilot.json")) is not None:
            return data
    return None


def pilot_arm(roots: Sequence[Path | str], task: str, regime: str, *, budget_s: float, algos: Sequence[str],
              seeds: int, sets: Sequence[str] = ()) -> Path | None:
    """The folder of ``regime``'s finished arm of ``task``'s pilot in the first of ``roots`` that holds
    one made as asked (the same budget, one cell per algorithm of ``algos`` with ``seeds`` seeds each,
    the same ``--set``), else None. An arm is finished once its ``launch.json`` is written (last)."""
    for root in roots:
        folder = pilot_folder(root, task) / regime
        launch = read_json(folder / "launch.json")
        if launch is None:
            continue
        if launch.get("budget_s") != budget_s or list(launch.get("set", [])) != list(sets):
            continue
        cells = load_results(folder)
        if sorted(c.algo for c in cells) == sorted(algos) and all(len(c.seeds) == seeds for c in cells):
            return folder
    return None


def grid_done(roots: Sequence[Path | str], task: str) -> dict[str, Any] | None:
    """The task's ``task.json`` from the first of ``roots`` whose grid has stopped for good
    (``STATUS_DONE``), else None."""
    for root in roots:
        data = read_json(layout.answer_spec_path(root, task))
        if data is not None and data.get("status") in STATUS_DONE:
            return data
    return None


def task_status(roots: Sequence[Path | str], task: str) -> str:
    """One line: where ``task`` stands in the answer (pilot, grid), from the first root that knows."""
    pilot = pilot_done(roots, task)
    if pilot is None:
        arms = sorted({p.parent.name for root in roots for p in pilot_folder(root, task).glob("*/launch.json")})
        return f"{task:<12} pilot: " + (f"arm(s) {', '.join(arms)} run, the table not yet" if arms else "not run")
    head = f"{task:<12} pilot: {pilot['winner']} (SAC-t, {pilot['budget_s']:g} s)"
    for root in roots:
        data = read_json(layout.answer_spec_path(root, task))
        if data is not None:
            reason = STATUS_DONE.get(data.get("status"), "unfinished: --next continues it on the same machine")
            return (f"{head}; grid: {len(data.get('algos', []))} algorithms x {data.get('seeds')} seeds on "
                    f"{data.get('preset')}, {data.get('env_steps', 0):,} env steps per seed in "
                    f"{len(data.get('calls', []))} command(s), {reason}")
    return f"{head}; grid: not run"
