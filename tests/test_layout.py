"""apaa_jax.analysis.layout: where results lie in a results folder; the committed results/ follows it, every
file in it cited by a document or read by a report; the package finds results only where it is told."""

import datetime
import re
import subprocess
from pathlib import Path

import pytest

from apaa_jax.analysis import answer, layout, report

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / layout.ROOT
DOCUMENTS = ["README.md", "BENCHMARKS.md", "docs/*.md", "apaa_jax/config/presets/*"]


# --------------------------------------------------------------------------- the layout's folders


def test_each_kind_of_result_has_its_folder_under_the_root(tmp_path):
    assert layout.summary_path(tmp_path) == tmp_path / "summary.json"
    assert layout.grid_folder(tmp_path, "paper-1") == tmp_path / "grids" / "paper-1"
    assert layout.bench_folder(tmp_path, "2026-12-13", card="h100") == tmp_path / "bench" / "2026-12-13-h100"
    assert layout.bench_folder(tmp_path, datetime.date(2026, 1, 2), card="cpu") == tmp_path / "bench" / "2026-01-02-cpu"
    today = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    assert layout.bench_folder(tmp_path, card="cpu") == tmp_path / "bench" / f"{today}-cpu"
    assert layout.pilot_folder(tmp_path, "hopper") == tmp_path / "pilot" / "hopper" == answer.pilot_folder(tmp_path, "hopper")
    assert layout.answer_folder(tmp_path, "ant") == tmp_path / "answer" / "ant" == answer.answer_folder(tmp_path, "ant")
    assert report.summary_file(tmp_path) == tmp_path / "results" / "summary.json"  # a repository's summary


@pytest.mark.parametrize("call, says", [
    (lambda: layout.grid_folder("r", "a/b"), "grid name: a plain folder name is needed; got 'a/b'"),
    (lambda: layout.grid_folder("r", ""), "grid name: a plain folder name is needed; got ''"),
    (lambda: layout.bench_folder("r", "13 Dec 2026", card="cpu"), "date: expected YYYY-MM-DD; got '13 Dec 2026'"),
    (lambda: layout.bench_folder("r", "2026-12-13", card="../x"), "card: a plain folder name is needed"),
    (lambda: layout.pilot_folder("r", ".hidden"), "task: a plain folder name is needed"),
])
def test_a_name_that_is_not_one_plain_folder_is_refused_with_one_line(call, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        call()


@pytest.mark.parametrize("device, card", [
    ("cpu x1", "cpu"), ("gpu:NVIDIA H100 80GB HBM3 x1", "h100"), ("gpu:NVIDIA H200 x8", "h200"),
    ("gpu:NVIDIA A100-SXM4-40GB x2", "a100"), ("gpu:NVIDIA GeForce RTX 4090 x1", "nvidia-geforce-rtx-4090"),
])
def test_a_bench_folder_names_the_card_as_the_committed_folders_do(device, card):
    assert layout.card_label(device) == card


def test_grid_folders_lists_the_grids_by_name(tmp_path):
    assert layout.grid_folders(tmp_path) == []
    for name in ("b", "a"):
        layout.grid_folder(tmp_path, name).mkdir(parents=True)
    assert layout.grid_folders(tmp_path) == [tmp_path / "grids" / "a", tmp_path / "grids" / "b"]


# --------------------------------------------------------------------------- the committed results


def committed_results() -> list[str]:
    """The files under results/, by their path from the repository root (git's list; every file where no git)."""
    try:
        out = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--", str(layout.ROOT)], check=True,
                             capture_output=True, text=True, timeout=60).stdout
        return sorted(p for p in out.split("\0") if p)
    except (OSError, subprocess.SubprocessError):
        return sorted(str(p.relative_to(REPO)) for p in RESULTS.rglob("*") if p.is_file())


def documents() -> dict[str, str]:
    return {str(p.relative_to(REPO)): p.read_text() for pattern in DOCUMENTS for p in sorted(REPO.glob(pattern))
            if p.is_file()}


def read_by_reports() -> list[str]:
    """What the reports read: the summary, the folders it names (experiments/report.py), each task's pilot
    and grid (experiments/answer.py --report); paths from the repository root, folders ending in /."""
    sources, _ = report.read_summary(report.summary_file(REPO))
    folders = [layout.pilot_folder(layout.ROOT, t) for t in answer.TASKS] + \
              [layout.answer_folder(layout.ROOT, t) for t in answer.TASKS]
    return [str(layout.summary_path(layout.ROOT)), *(s.path.rstrip("/") + "/" for s in sources),
            *(f"{folder}/" for folder in folders)]


def cited(path: str, docs: dict[str, str], read: list[str]) -> bool:
    """Whether a document names ``path`` (from the repository root, or from results/bench/ as BENCHMARKS.md's
    tables do), a folder holding it (below results/<kind>/), or, in a document that names its
    results/bench/<date>-<card>/ folder, its name in that folder; or a report reads it."""
    parts = Path(path).parts  # results, <kind>, <folder>, ...
    names = [path] + [str(Path(*parts[:i])) + "/" for i in range(3, len(parts))]
    if parts[1] == "bench":
        inside = Path(*parts[2:])
        names += [str(inside)] + [str(Path(*inside.parts[:i])) + "/" for i in range(2, len(inside.parts))]
    if any(path == r or path.startswith(r) for r in read if r.endswith("/") or r == path):
        return True
    whole = [re.compile(r"(?<![\w.-])" + re.escape(name) + r"(?![\w.-])") for name in names]  # not part of a longer name
    for text in docs.values():
        if any(name.search(text) for name in whole):
            return True
        if parts[1] == "bench" and len(parts) > 3 and parts[2] in text:
            tail = parts[3] if len(parts) == 4 else parts[3] + "/"
            if f"`{tail}`" in text:
                return True
    return False


def test_every_committed_results_file_is_cited_by_a_document_or_read_by_a_report():
    """Each file under results/ is evidence a document points at (or a report's input): none lies there unread."""
    docs, read = documents(), read_by_reports()
    files = committed_results()
    assert files and all(Path(p).parts[1] in ("bench", "grids", "pilot", "answer") or p == "results/summary.json"
                         for p in files), "results/ holds only the layout's folders (apaa_jax.analysis.layout)"
    uncited = [p for p in files if not cited(p, docs, read)]
    assert not uncited, f"cited by no document and read by no report: {uncited}"


def test_no_committed_results_folder_is_a_raw_run_directory():
    """Runs are committed as their compact cells (apaa_jax.analysis.results), not as run directories."""
    raw = [p for p in committed_results() if Path(p).name in ("config.yaml", "metrics.jsonl", "console.log")]
    assert not raw


def test_the_citation_scan_finds_a_file_no_document_names():
    docs = {"B.md": "raw `results/bench/2026-12-13-h100/a.json`, `b.json`; `2026-12-15-cpu/cohort/`, `other/`"}
    assert cited("results/bench/2026-12-13-h100/a.json", docs, [])
    assert cited("results/bench/2026-12-13-h100/b.json", docs, [])  # by its name beside its folder's
    assert cited("results/bench/2026-12-15-cpu/cohort/v/hopper-apaa.json", docs, [])
    assert cited("results/bench/2026-12-15-cpu/other/v/hopper-apaa.json", docs, [])
    assert not cited("results/bench/2026-12-13-h100/c.json", docs, [])
    assert not cited("results/bench/2026-12-14-cpu/b.json", docs, [])  # another day's b.json
    assert cited("results/grids/g/hopper-apaa.json", docs, ["results/grids/g/"])


# --------------------------------------------------------------------------- the package finds no results by itself


def test_no_module_of_the_package_looks_for_results_by_its_own_install_location():
    """A module's own location is its code's (package data, the git commit of the code), never where results
    are: the results folder is an argument, its folder names are apaa_jax.analysis.layout's alone."""
    package = REPO / "apaa_jax"
    offences = []
    for path in sorted(package.rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            where = f"{path.relative_to(REPO)}:{number}: {line.strip()}"
            if "__file__" in line and re.search(r"parents|\.parent\.parent|\.\.|results", line):
                offences.append(where)
            if path.name != "layout.py" and re.search(r"""(Path\(\s*|/\s*)["'](results|grids|bench)["']""", line):
                offences.append(where)
    assert not offences, offences
