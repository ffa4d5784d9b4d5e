"""Where results lie in a results folder: the one module that knows its folder names.

Every function takes the results folder as ``root``; the package never assumes where it is (not
beside its own install location). The command-line scripts default to ``results`` in the current
directory (``ROOT``), the repository's ``results/`` when run from the repository root. A results
folder holds:

* ``summary.json``: the source of README.md's results table and docs/results.md's opening
  (``apaa_jax.analysis.report``);
* ``grids/<name>/``: a grid of ``experiments/run_grid.py``: its compact cells (``<task>-<algo>.json``
  and ``.csv``, ``apaa_jax.analysis.results``), its ``grid.json`` (the command and the cells) and the
  tables and figures ``experiments/plot.py`` draws from the cells;
* ``bench/<date>-<card>/``: what was measured on one kind of machine on one day, as BENCHMARKS.md
  cites it: a benchmark script's ``<name>.json`` (and the figure drawn from it), a training run's
  cell in ``<name>/``, a cohort of ``experiments/compare_variants.py`` as ``<name>/<variant>/`` cells
  beside its ``summary.json``;
* ``pilot/<task>/`` and ``answer/<task>/``: the answer's pilot and grid (``apaa_jax.analysis.answer``).

No file's name says which code made it: a cell records its commit in ``git``.
"""

from __future__ import annotations

import datetime
import re
from pathlib import Path

__all__ = ["ROOT", "SUMMARY_NAME", "GRID_SPEC_NAME", "summary_path", "grid_folder", "grid_folders", "bench_folder",
           "card_label", "pilot_folder", "answer_folder", "ANSWER_SPEC_NAME", "answer_spec_path"]

ROOT = Path("results")  # the scripts' default results folder, relative to the current directory
SUMMARY_NAME = "summary.json"
GRID_SPEC_NAME = "grid.json"  # what experiments/run_grid.py records of a grid beside its cells
ANSWER_SPEC_NAME = "task.json"  # what experiments/answer.py records of a task's grid beside its cells
_GRIDS, _BENCH, _PILOT, _ANSWER = "grids", "bench", "pilot", "answer"


def _plain(name: str, what: str) -> str:
    """``name`` if it is one plain folder name; ValueError naming ``what`` otherwise."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise ValueError(f"{what}: a plain folder name is needed; got {name!r}")
    return name


def summary_path(root: Path | str) -> Path:
    """The summary the documents' generated blocks render from."""
    return Path(root) / SUMMARY_NAME


def grid_folder(root: Path | str, name: str) -> Path:
    """The folder of the grid called ``name``."""
    return Path(root) / _GRIDS / _plain(name, "grid name")


def grid_folders(root: Path | str) -> list[Path]:
    """Every grid's folder under ``root``, by name."""
    grids = Path(root) / _GRIDS
    return sorted(p for p in grids.iterdir() if p.is_dir()) if grids.is_dir() else []


def card_label(device: str) -> str:
    """The short name of a card in a bench folder's name, from ``results.device_name()``'s text:
    ``cpu x1`` → ``cpu``, ``gpu:NVIDIA H100 80GB HBM3 x1`` → ``h100``, ``gpu:NVIDIA H200 x1`` → ``h200``
    (a model name such as A100, L4, H100 in the device kind; else the kind, lower-cased, as a slug)."""
    kind = re.sub(r"\s+x\d+$", "", device.strip())
    platform, _, model = kind.partition(":")
    if not model:
        return platform.lower() or "unknown"
    named = re.search(r"\b([A-Z]{1,2}\d{1,4}[A-Za-z]?)\b", model)
    return (named.group(1) if named else re.sub(r"[^a-z0-9]+", "-", model.lower()).strip("-")).lower()


def bench_folder(root: Path | str, date: datetime.date | str | None = None, *, card: str) -> Path:
    """The folder of what was measured on ``card`` (``card_label``'s name, e.g. of this machine's
    ``apaa_jax.analysis.results.device_name()``) on ``date`` (a date or ``YYYY-MM-DD``; default: today, UTC)."""
    if date is None:
        date = datetime.datetime.now(datetime.timezone.utc).date()
    day = date.isoformat() if isinstance(date, datetime.date) else str(date)
    if not re.fullmatch(r"\d{4}-\d{2}-\d{2}", day):
        raise ValueError(f"date: expected YYYY-MM-DD; got {day!r}")
    return Path(root) / _BENCH / f"{day}-{_plain(card, 'card')}"


def pilot_folder(root: Path | str, task: str) -> Path:
    """The answer's pilot of ``task``: a folder per regime (arm) and ``pilot.json``."""
    return Path(root) / _PILOT / _plain(task, "task")


def answer_folder(root: Path | str, task: str) -> Path:
    """The answer's grid of ``task``: its cells and ``task.json``."""
    return Path(root) / _ANSWER / _plain(task, "task")


def answer_spec_path(root: Path | str, task: str) -> Path:
    """The answer grid's record of ``task`` (protocol, commands, status, untrained return)."""
    return answer_folder(root, task) / ANSWER_SPEC_NAME
