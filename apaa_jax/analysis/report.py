"""The answer to "does APAA beat SAC?" as generated text: README.md's results table and the opening of
docs/results.md, both rendered from one committed source of the figures, ``results/summary.json``.

The source is a list of plain rows (``Row``), one per task, protocol, algorithm and budget: the final
return's IQM over seeds with its stratified bootstrap interval at the env steps per seed it is compared
at, and for each baseline APAA's IQM difference with its interval and Holm-adjusted permutation p
(``apaa_jax.analysis.stats``, docs/results.md#method), beside the task's untrained return. The renderers take rows,
not files, so rows from any grid render the same way:

* ``comparison_rows(sources, protocol=...)``: rows from loaded cells (``apaa_jax.analysis.results``), APAA against
  each baseline at the env steps both reached, pairs taken within one results folder;
* ``summary_rows(sources, root)``: the same from the folders a summary names (``Source``), so the
  committed source regenerates from the committed results;
* ``readme_table(rows)`` and ``results_opening(rows)``: the Markdown (pure: rows in, text out);
* ``updated_files`` (what the summary and the documents should read), ``differing`` and ``write_files``.

``experiments/report.py`` runs them; tests/test_report.py keeps the documents equal to the source.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from apaa_jax.analysis import layout, results, stats
from apaa_jax.runs import atomic_write, rundir

__all__ = ["Row", "Source", "ANSWER_PROTOCOL", "PROTOCOL_LABELS", "DOCUMENTS", "summary_file", "untrained_return", "recorded_untrained",
           "comparison_rows",
           "summary_rows", "verdict", "readme_table", "results_opening", "read_summary", "summary_text",
           "replace_block", "block", "rendered_documents", "updated_files", "differing", "write_files"]

FORMAT = 1
KIND = "apaa_jax.summary"
LEVEL = 0.95  # the intervals' level
ALPHA = 0.05  # a difference counts where its Holm-adjusted p is below this (1 − LEVEL)
# How the documents name a protocol; a label not listed is printed as it is.
# The protocol of the answer's grids: each task on its pilot-chosen default (``apaa_jax.analysis.answer``).
ANSWER_PROTOCOL = "default"
PROTOCOL_LABELS = {ANSWER_PROTOCOL: "the task's default", "paper": "paper protocol", "throughput": "throughput regime",
                   "fast": "`fast` settings"}


@dataclasses.dataclass(frozen=True)
class Row:
    """One algorithm's final return on one task under one protocol, cut at ``env_steps`` per seed.

    ``iqm``, ``low``, ``high``: the IQM over ``seeds`` and its stratified bootstrap interval. ``wall_s``: the
    run's seconds from launch at its last evaluation within the cut (None: not logged). ``untrained``: the
    task's return before any update under this protocol, IQM over seeds (None: not measured). On a
    baseline's row, ``diff``, ``diff_low``, ``diff_high``: IQM(reference) − IQM(this) at the same cut,
    ``p``: the permutation test's two-sided p, ``p_holm``: p Holm-adjusted over the task's baselines under
    this protocol; all None on the reference's own rows. ``source``: the results folder it was read from
    (its path from the repository root, in a summary).
    """

    task: str
    protocol: str
    algo: str
    iqm: float
    low: float
    high: float
    seeds: int
    env_steps: int
    wall_s: float | None = None
    untrained: float | None = None
    reference: str = "apaa"
    diff: float | None = None
    diff_low: float | None = None
    diff_high: float | None = None
    p: float | None = None
    p_holm: float | None = None
    source: str = ""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Row":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"summary row: unknown field(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
        return cls(**data)


@dataclasses.dataclass(frozen=True)
class Source:
    """A results folder (or a run directory) of one protocol, by its path from the repository root."""

    protocol: str
    path: str


# --------------------------------------------------------------------------- rows from results


def untrained_return(cells: Iterable[results.CellResult], reference: str = "apaa") -> dict[str, float]:
    """Per task, the IQM over seeds of ``reference``'s evaluation return before its first update (each
    seed's mean over its evaluations at fewer env steps than ``warmup_steps``); tasks with no such
    evaluation are left out. Several cells of a task pool their seeds."""
    seeds: dict[str, list[np.ndarray]] = {}
    for c in cells:
        before = np.asarray(c.env_steps) < int(c.config.get("warmup_steps", 0))
        if c.algo == reference and before.any():
            seeds.setdefault(c.env, []).append(np.asarray(c.eval_return, dtype=float)[:, before].mean(axis=1))
    return {task: float(stats.iqm(np.concatenate(parts))) for task, parts in seeds.items()}


def _wall_at(cell: results.CellResult, env_steps: float) -> float | None:
    wall = np.asarray(cell.wall_s, dtype=float)[np.asarray(cell.env_steps) <= env_steps]
    return float(wall[-1]) if wall.size and math.isfinite(wall[-1]) else None


def comparison_rows(sources: Mapping[str, Sequence[results.CellResult]], *, protocol: str, reference: str = "apaa",
                    untrained: Mapping[str, float] | None = None, k: int = 10, n_boot: int = 10_000,
                    seed: int = 0) -> list[Row]:
    """APAA (``reference``) against every baseline of every task in ``sources`` (``{name: cells}``, one
    results folder each, all of one ``protocol``): for each (task, baseline) the folder where the two ran
    longest together (each pair from one folder: one grid, its seeds and settings), both cut at the env
    steps per seed both reached (``stats.iqm_table`` on the pair); the p-values of a task's baselines
    Holm-adjusted together. The reference gets a row at each cut its pairs use. ``untrained`` (per task;
    default ``untrained_return`` of all the cells) goes into every row of the task. Figures are kept to 6
    significant digits, as the summary file keeps them."""
    everything = [c for cells in sources.values() for c in cells]
    untrained = untrained_return(everything, reference) if untrained is None else dict(untrained)
    best: dict[tuple[str, str], tuple[int, str, results.CellResult, results.CellResult]] = {}
    for name, cells in sources.items():
        by_key = {(c.env, c.algo): c for c in cells}
        for (task, algo), cell in by_key.items():
            ref = by_key.get((task, reference))
            reach = min(int(cell.env_steps[-1]), int(ref.env_steps[-1])) if ref and algo != reference else None
            if reach is not None and ((task, algo) not in best or reach > best[(task, algo)][0]):
                best[(task, algo)] = (reach, name, ref, cell)
    rows: list[Row] = []
    for task in dict.fromkeys(task for task, _ in sorted(best, key=lambda key: results.order_key(*key))):
        pairs = [best[key] for key in sorted(best, key=lambda key: results.order_key(*key)) if key[0] == task]
        tables = [{r["algo"]: r for r in stats.iqm_table([ref, cell], reference=reference, k=k, level=LEVEL,
                                                           n_boot=n_boot, seed=seed, metrics=("final",))}
                  for _, _, ref, cell in pairs]
        adjusted = stats.holm([table[cell.algo]["final_p"] for (*_, cell), table in zip(pairs, tables)])
        made: dict[tuple, Row] = {}
        for (_, name, ref, cell), table, p_holm in zip(pairs, tables, adjusted):
            own, base = table[reference], table[cell.algo]
            cut = int(base["budget"])
            common = dict(task=task, protocol=protocol, env_steps=cut, untrained=_sig(untrained.get(task)),
                          reference=reference, source=name)
            made.setdefault((name, cut, reference), Row(
                algo=reference, iqm=_sig(own["final_iqm"]), low=_sig(own["final_low"]), high=_sig(own["final_high"]),
                seeds=own["seeds"], wall_s=_sig(_wall_at(ref, cut)), **common))
            made[(name, cut, cell.algo)] = Row(
                algo=cell.algo, iqm=_sig(base["final_iqm"]), low=_sig(base["final_low"]), high=_sig(base["final_high"]),
                seeds=base["seeds"], wall_s=_sig(_wall_at(cell, cut)), diff=_sig(base["final_diff"]),
                diff_low=_sig(base["final_diff_low"]), diff_high=_sig(base["final_diff_high"]), p=_sig(base["final_p"]),
                p_holm=_sig(float(p_holm)), **common)
        rows += sorted(made.values(), key=lambda r: (-r.env_steps, r.source, r.algo != reference,
                                                     results.order_key(r.task, r.algo)))
    return rows


def _sig(x: float | None) -> float | None:
    """``x`` to 6 significant digits (None and non-finite values as None)."""
    return float(f"{x:.6g}") if x is not None and math.isfinite(x) else None


def _load(path: Path) -> list[results.CellResult]:
    """A results folder's cells, or a run directory (config.yaml and metrics.jsonl) as one cell."""
    if (path / rundir.CONFIG_NAME).is_file():
        return [results.read_run_curves(path)]
    return results.load_results(path)


def recorded_untrained(folder: Path | str, reference: str = "apaa") -> dict[str, float]:
    """``{task: IQM over seeds}`` of ``reference``'s untrained return that an answer grid's record beside its
    cells holds (``layout.ANSWER_SPEC_NAME``, written by ``experiments/answer.py --untrained``: the grid's
    initial policies evaluated as the grid evaluates); ``{}`` for a folder without one."""
    path = Path(folder) / layout.ANSWER_SPEC_NAME
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    figures = (data.get("untrained_return") or {}).get(reference)
    return {data["task"]: float(stats.iqm(np.asarray(figures, dtype=float)))} if figures else {}


def summary_rows(sources: Sequence[Source], root: Path | str, **options: Any) -> list[Row]:
    """``comparison_rows`` of each protocol's ``sources`` (paths from ``root``), the protocols in their
    order of first appearance; ``options`` go to ``comparison_rows``. A task's untrained return is the one its
    answer grid records (``recorded_untrained``) where a source holds one, else ``untrained_return`` of the
    protocol's cells."""
    root = Path(root)
    rows: list[Row] = []
    for protocol in dict.fromkeys(s.protocol for s in sources):
        paths = [s.path for s in sources if s.protocol == protocol]
        folders = {path: _load(root / path) for path in paths}
        untrained = untrained_return([c for cells in folders.values() for c in cells],
                                     options.get("reference", "apaa"))
        for path in paths:
            untrained.update(recorded_untrained(root / path, options.get("reference", "apaa")))
        rows += comparison_rows(folders, protocol=protocol, **{"untrained": untrained, **options})
    return rows


# --------------------------------------------------------------------------- the files


def summary_text(sources: Sequence[Source], rows: Sequence[Row]) -> str:
    """The summary file's text: its sources, then one row per line (figures to 6 significant digits)."""
    lines = [json.dumps({name: _sig(v) if isinstance(v, float) else v for name, v in dataclasses.asdict(r).items()},
                        ensure_ascii=False) for r in rows]
    head = json.dumps(dict(format=FORMAT, kind=KIND, level=LEVEL, sources=[dataclasses.asdict(s) for s in sources]),
                      ensure_ascii=False)[:-1]
    return head + ',\n "rows": [\n  ' + ",\n  ".join(lines) + "\n ]\n}\n"


def read_summary(path: Path | str) -> tuple[list[Source], list[Row]]:
    """A summary file's sources and rows; ValueError naming what is wrong if it is not one."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err})") from None
    if not isinstance(data, dict) or data.get("kind") != KIND or data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a results summary (kind={KIND!r}, format {FORMAT})")
    return [Source(**s) for s in data["sources"]], [Row.from_dict(r) for r in data["rows"]]


# --------------------------------------------------------------------------- the Markdown


def _n(x: float, signed: bool = False) -> str:
    """A figure as the documents print it: thousands separated, the minus sign U+2212."""
    text = f"{x:+,.0f}" if signed else f"{x:,.0f}"
    text = "+0" if text in ("-0", "+0") and signed else ("0" if text == "-0" else text)
    return text.replace("-", "−")


def _ci(value: float, low: float, high: float, signed: bool = False) -> str:
    return f"{_n(value, signed)} [{_n(low)}, {_n(high)}]"


def _p(p: float) -> str:
    return "Holm p < 0.0001" if p < 1e-4 else f"Holm p = {p:.2g}"


def _label(algo: str) -> str:
    from apaa_jax.agents import ALGORITHMS, algorithm
    return algorithm(algo).label if algo in ALGORITHMS else algo


def _protocol(name: str) -> str:
    return PROTOCOL_LABELS.get(name, name)


def _learnt(row: Row) -> bool:
    """Is the row's interval above the task's untrained return (True where that is not measured)?"""
    return row.untrained is None or row.low > row.untrained


def verdict(reference: Row, baseline: Row) -> str:
    """``"did not learn"`` where neither interval lies above the untrained return; else ``"behind"`` or
    ``"ahead"`` where the Holm-adjusted p is below ``ALPHA``; else ``"not told apart"``."""
    if not _learnt(reference) and not _learnt(baseline):
        return "did not learn"
    if baseline.p_holm is not None and baseline.p_holm < ALPHA:
        return "behind" if baseline.diff < 0 else "ahead"
    return "not told apart"


def _groups(rows: Sequence[Row]) -> dict[tuple[str, str], list[tuple[Row, Row]]]:
    """Per (task, protocol), in the rows' order, each baseline's row with the reference's at its cut."""
    refs = {(r.task, r.protocol, r.source, r.env_steps): r for r in rows if r.algo == r.reference}
    out: dict[tuple[str, str], list[tuple[Row, Row]]] = {}
    for r in rows:
        if r.algo != r.reference:
            ref = refs.get((r.task, r.protocol, r.source, r.env_steps))
            if ref is None:
                raise ValueError(f"summary: {r.task} {r.protocol} {r.algo} at {r.env_steps:,} env steps has no "
                                 f"{r.reference} row at that cut (source {r.source})")
            out.setdefault((r.task, r.protocol), []).append((ref, r))
    return out


_VERDICTS = ("behind", "ahead", "not told apart", "did not learn")
_PHRASE = {"behind": "behind", "ahead": "ahead of", "not told apart": "not told apart from",
           "did not learn": "did not learn, nor did"}


def _seeds(pairs: Sequence[tuple[Row, Row]]) -> str:
    counts = {r.seeds for pair in pairs for r in pair}
    return f"{counts.pop()} seeds each" if len(counts) == 1 else f"{min(counts)}–{max(counts)} seeds per algorithm"


def _steps(pairs: Sequence[tuple[Row, Row]]) -> str:
    steps = sorted({b.env_steps for _, b in pairs})
    text = f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}–{steps[-1]:,}"
    return f"{text} env steps per seed"


def _entries(pairs: Sequence[tuple[Row, Row]], *, budgets: bool, p: bool) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for ref, b in pairs:
        text = f"{_label(b.algo)} {_ci(b.diff, b.diff_low, b.diff_high, signed=True)}"
        extras = ([_p(b.p_holm)] if p else []) + ([f"at {b.env_steps:,}"] if budgets else [])
        out.setdefault(verdict(ref, b), []).append(text + (f" ({', '.join(extras)})" if extras else ""))
    return out


def _tasks(rows: Sequence[Row], tasks: Sequence[str] | None) -> list[str]:
    if tasks is not None:
        return list(tasks)
    from apaa_jax.envs import MJX_ENV_NAMES
    return list(dict.fromkeys([*MJX_ENV_NAMES, *(r.task for r in rows)]))


def _protocols(rows: Sequence[Row], protocols: Sequence[str] | None) -> list[str]:
    return list(protocols) if protocols is not None else list(dict.fromkeys(r.protocol for r in rows))


def _untrained(pairs: Sequence[tuple[Row, Row]]) -> str:
    value = pairs[0][0].untrained
    return "untrained not measured" if value is None else f"untrained {_n(value)}"


def readme_table(rows: Sequence[Row], *, tasks: Sequence[str] | None = None,
                 protocols: Sequence[str] | None = None) -> str:
    """README.md's results table: a row per task, a column per protocol, each cell APAA's verdict against
    each baseline with APAA − baseline's interval (``verdict``), the seeds, the env steps per seed and the
    untrained return; "not measured" where a task has no rows under a protocol."""
    groups = _groups(rows)
    protocols = _protocols(rows, protocols)
    lines = ["| task | " + " | ".join(_protocol(p) for p in protocols) + " |", "| --- |" + " --- |" * len(protocols)]
    for task in _tasks(rows, tasks):
        cells = []
        for protocol in protocols:
            pairs = groups.get((task, protocol))
            if not pairs:
                cells.append("not measured")
                continue
            budgets = len({b.env_steps for _, b in pairs}) > 1
            entries = _entries(pairs, budgets=budgets, p=False)
            parts = [f"{_PHRASE[v]} {', '.join(entries[v])}" for v in _VERDICTS if v in entries]
            where = f"{_seeds(pairs)}, {_steps(pairs)}, {_untrained(pairs)}"
            cells.append(f"APAA {'; '.join(parts)} ({where})")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def results_opening(rows: Sequence[Row], *, tasks: Sequence[str] | None = None,
                    protocols: Sequence[str] | None = None, link: str = "../") -> str:
    """docs/results.md's opening: a table of every algorithm's final-return IQM per task, protocol and cut,
    then one paragraph per task with APAA's verdict against each baseline (difference, interval, Holm p),
    or "not measured". ``link`` prefixes the links to the rows' sources (paths from the repository root)."""
    from apaa_jax.agents import ALGORITHMS

    groups = _groups(rows)
    protocols = _protocols(rows, protocols)
    reference = next((r.reference for r in rows), "apaa")
    algos = [reference] + [a for a in ALGORITHMS if a != reference and any(r.algo == a for r in rows)]
    lines = ["| task | protocol | env steps per seed | seeds | " + " | ".join(_label(a) for a in algos)
             + " | untrained | results |", "| --- " * (len(algos) + 6) + "|"]
    cuts = dict.fromkeys((r.task, r.protocol, r.env_steps, r.source) for r in rows)
    order = {t: i for i, t in enumerate(_tasks(rows, tasks))}
    for task, protocol, steps, source in sorted(cuts, key=lambda c: (order.get(c[0], len(order)),
                                                                     protocols.index(c[1]), -c[2])):
        here = {r.algo: r for r in rows if (r.task, r.protocol, r.env_steps, r.source) == (task, protocol, steps, source)}
        seeds = sorted({r.seeds for r in here.values()})
        untrained = next(iter(here.values())).untrained
        seeds_text = str(seeds[0]) if len(seeds) == 1 else f"{seeds[0]}–{seeds[-1]}"
        lines.append(f"| {task} | {_protocol(protocol)} | {steps:,} | {seeds_text} | "
                     + " | ".join(_ci(here[a].iqm, here[a].low, here[a].high) if a in here else "" for a in algos)
                     + f" | {'–' if untrained is None else _n(untrained)} | [{Path(source).name}]({link}{source}/) |")
    text = ["\n".join(lines), "",
            "Final return (the mean of the last tenth of the evaluations within the cut, at least the last one and at "
            "most 10), IQM over seeds [95 % stratified bootstrap interval]; a blank: that algorithm is compared with APAA "
            "at another cut, or did not run. Untrained: APAA's policy before its first update, IQM over seeds. Each "
            "baseline is compared with APAA from one grid, at the env steps per seed both reached; p is the "
            "two-sided permutation test of the IQM difference, Holm-adjusted over the task's baselines "
            "([Method](#method)).", ""]
    for task in _tasks(rows, tasks):
        parts = []
        for protocol in protocols:
            pairs = groups.get((task, protocol))
            if not pairs:
                parts.append(f"{_protocol(protocol).capitalize()}: not measured.")
                continue
            budgets = len({b.env_steps for _, b in pairs}) > 1
            entries = _entries(pairs, budgets=budgets, p=True)
            said = "; ".join(f"{_PHRASE[v]} {', '.join(entries[v])}" for v in _VERDICTS if v in entries)
            where = f"{_seeds(pairs)}, {_steps(pairs)}, {_untrained(pairs)}"
            parts.append(f"{_protocol(protocol).capitalize()} ({where}): APAA {said}.")
        text.append(f"- **{task}.** " + " ".join(parts))
    return "\n".join(text)


# --------------------------------------------------------------------------- the documents

# Each document's generated block: its path from the repository root, its markers and its renderer.
DOCUMENTS = {
    "README.md": ("<!-- results table: generated by apaa_jax.analysis.report.readme_table() from results/summary.json; "
                  "tests/test_report.py keeps it equal -->", "<!-- end of results table -->", readme_table),
    "docs/results.md": ("<!-- results opening: generated by apaa_jax.analysis.report.results_opening() from "
                        "results/summary.json; tests/test_report.py keeps it equal -->",
                        "<!-- end of results opening -->", results_opening),
}


def replace_block(text: str, start: str, end: str, body: str) -> str:
    """``text`` with what lies between the ``start`` and ``end`` marker lines replaced by ``body``;
    ValueError where either marker is missing, or not once each in that order."""
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise ValueError(f"the markers {start!r} and {end!r} must each appear once, in that order")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{body.strip()}\n{end}{tail}"


def block(text: str, start: str, end: str) -> str:
    """What lies between the marker lines of ``text`` (stripped)."""
    return text.split(start, 1)[1].split(end, 1)[0].strip()


def rendered_documents(root: Path | str, rows: Sequence[Row]) -> dict[Path, str]:
    """Each of ``DOCUMENTS`` under ``root`` as it reads with its generated block rendered from ``rows``."""
    out = {}
    for name, (start, end, render) in DOCUMENTS.items():
        path = Path(root) / name
        out[path] = replace_block(path.read_text(), start, end, render(rows))
    return out


def summary_file(root: Path | str) -> Path:
    """The summary of the repository at ``root``: in its results folder (``apaa_jax.analysis.layout``)."""
    return layout.summary_path(Path(root) / layout.ROOT)


def updated_files(root: Path | str, sources: Sequence[Source] | None = None, *, recompute: bool = True,
                  **options: Any) -> dict[Path, str]:
    """What ``results/summary.json`` and each of ``DOCUMENTS`` under ``root`` should read, without writing:
    the summary's rows recomputed (``summary_rows``, ``options`` to ``comparison_rows``) from ``sources``
    (default: the summary's own), or with ``recompute=False`` taken as they are, and each document's block
    rendered from them. FileNotFoundError or ValueError (one line) on a missing or bad input."""
    path = summary_file(root)
    kept_sources, rows = read_summary(path) if path.exists() else (None, None)
    sources = list(sources or kept_sources or [])
    if not sources:
        raise ValueError(f"{path} does not exist: name its sources (PROTOCOL=PATH)")
    if recompute or rows is None:
        rows = summary_rows(sources, root, **options)
    return {path: summary_text(sources, rows), **rendered_documents(root, rows)}


def differing(files: Mapping[Path, str]) -> list[Path]:
    """Those of ``files`` (``{path: text}``) that do not yet read so."""
    return [path for path, text in files.items() if not path.exists() or path.read_text() != text]


def write_files(files: Mapping[Path, str]) -> list[Path]:
    """Write those of ``files`` that differ, each through a temporary file and a rename; returns them."""
    changed = differing(files)
    for path in changed:
        atomic_write.write_text(path, files[path])
    return changed
