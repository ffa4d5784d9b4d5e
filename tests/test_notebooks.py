"""Every notebook in notebooks/ runs top to bottom on a CPU in tiny mode, makes what it says it makes (checked
file by file and figure by figure), and is committed without outputs.

Tiny mode is the environment variable ``APAA_NOTEBOOK_TINY=1``, which each notebook reads to
shrink its budget. The kernel is this interpreter, with this checkout first on its path, and
runs in a temporary directory, so nothing is written into the repository. It inherits the
session's persistent XLA cache (conftest), which the tests share.
"""

from __future__ import annotations

import ast
import base64
import json
import os
import re
import sys
from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = 900  # a cell that trains compiles MJX programs: minutes on a 2-core CPU


def test_the_quickstart_notebook_exists():
    assert "quickstart.ipynb" in [path.name for path in NOTEBOOKS]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.name)
def test_notebooks_are_committed_without_outputs(path):
    notebook = nbformat.read(path, as_version=4)
    nbformat.validate(notebook)
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: cell {index} has outputs"


@pytest.fixture(scope="module")
def kernel_spec_dir(tmp_path_factory) -> Path:
    """A kernel spec that starts an IPython kernel of this very interpreter."""
    spec_dir = tmp_path_factory.mktemp("kernels")
    (spec_dir / "this-python").mkdir()
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "this interpreter", "language": "python"}
    (spec_dir / "this-python" / "kernel.json").write_text(json.dumps(spec))
    return spec_dir


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.name)
def test_notebooks_run_in_tiny_mode(path, kernel_spec_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("APAA_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # tiny mode's synthetic results folder goes there, not /tmp
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    notebook = nbformat.read(path, as_version=4)
    manager = KernelManager(kernel_name="this-python",
                            kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(kernel_spec_dir)]))
    client = NotebookClient(notebook, km=manager, timeout=CELL_TIMEOUT_S,
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, naming the cell and its traceback, if a cell fails
    ran = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert all(cell.execution_count for cell in ran)
    assert not [o for cell in ran for o in cell.outputs if o.output_type == "error"]
    CHECK_PRODUCTS[path.name](ran, tmp_path)


def printed(cell) -> str:
    return "".join(o.text for o in cell.outputs if o.output_type == "stream" and o.name == "stdout")


def shown(cell, mime: str) -> list:
    return [o.data[mime] for o in cell.outputs if o.output_type in ("display_data", "execute_result") and mime in o.data]


def check_quickstart(cells, tmp_path: Path) -> None:
    """The tiny hopper run's directory, the HTML (and, where MuJoCo renders, the MP4) of the episode the
    notebook printed, and the evaluation of the checkpoint, which reproduces the run's last logged one."""
    import imageio.v2 as imageio
    import numpy as np

    from apaa_jax.runs import checkpoint, rundir
    from conftest import TINY_TASK
    from test_render import embedded_system

    run_dir = tmp_path / "runs" / "quickstart-hopper"
    rows = rundir.read_metrics(run_dir)
    assert [row["env_steps"] for row in rows] == list(range(TINY_TASK["eval_every"], TINY_TASK["total_steps"] + 1,
                                                             TINY_TASK["eval_every"]))
    assert rundir.read_config(run_dir)["env"] == "hopper" and checkpoint.has_checkpoint(run_dir)
    text = "".join(printed(cell) for cell in cells)
    frames = int(re.search(r"^(\d+) frames, return", text, re.M).group(1))
    assert len(embedded_system((tmp_path / "policy.html").read_text())["states"]["x"]) == frames
    backend = re.search(r"^MuJoCo GL backend: (\S+)", text, re.M).group(1)
    if backend != "None":  # a backend renders here: the MP4 must have been made, one frame per state
        reader = imageio.get_reader(tmp_path / "policy.mp4")
        try:
            assert sum(1 for _ in reader) == frames
        finally:
            reader.close()
    else:
        assert not (tmp_path / "policy.mp4").exists() and "MP4 needs an OpenGL backend" in text
    evaluated = float(re.search(r"^seed 0: return (\S+) ", text, re.M).group(1))
    logged = json.loads(re.search(r"^logged at the end of training: (\[.*\])", text, re.M).group(1))
    assert logged == rows[-1]["eval_return"] and evaluated == pytest.approx(logged[0], rel=1e-4, abs=1e-3)
    action = json.loads(re.sub(r"\s+", ",", re.search(r"^action for a zero observation: \[(.*)\]", text,
                                                       re.M).group(1).strip()).join("[]"))
    assert len(action) == 3 and np.all(np.abs(action) <= 1.0)  # hopper's three torques


def check_reproduce_figures(cells, tmp_path: Path) -> None:
    """The synthetic results folder tiny mode made (under the kernel's TMPDIR), each figure a drawn image,
    and the table exactly what apaa_jax.analysis.stats and apaa_jax.analysis.plots make of that folder's files."""
    import io

    import matplotlib.image
    import numpy as np

    from apaa_jax.analysis import plots, results, stats

    folder = Path(re.search(r"^results: (.+)$", printed(cells[0]), re.M).group(1))
    assert folder.parent == tmp_path and folder.name.startswith("apaa-synthetic-results-")
    loaded = results.load_results(folder)
    made = results.synthetic_cells(seeds=3, evaluations=8)
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{c.env}-{c.algo}.{ext}" for c in made
                                                              for ext in ("json", "csv"))
    for got, want in zip(sorted(loaded, key=lambda c: c.name), sorted(made, key=lambda c: c.name)):
        assert got.synthetic and got.name == want.name
        np.testing.assert_allclose(got.eval_return, want.eval_return, rtol=1e-5)  # written to 6 significant digits
    assert results.overview(loaded) in printed(cells[0])
    for cell in cells[1:4]:  # Fig. 2, 3, 5
        images = shown(cell, "image/png")
        assert images, cell.source
        for png in images:
            pixels = matplotlib.image.imread(io.BytesIO(base64.b64decode(png)), format="png")
            assert min(pixels.shape[:2]) > 200 and pixels[..., :3].std() > 0.05  # a drawn figure, not a blank
    assert shown(cells[4], "text/markdown") == [plots.table_markdown(stats.summary_table(loaded))]


CHECK_PRODUCTS = {"quickstart.ipynb": check_quickstart, "reproduce_figures.ipynb": check_reproduce_figures}


def test_every_notebook_has_its_products_checked():
    assert sorted(CHECK_PRODUCTS) == [path.name for path in NOTEBOOKS]


def test_the_quickstart_tiny_mode_trains_the_tests_tiny_hopper():
    """CI compiles the tiny hopper once for the notebook, test_tasks and test_render (conftest's
    TINY_TASK) only while the notebook's tiny overrides are exactly those."""
    from conftest import TINY_TASK

    source = "\n".join(cell.source for cell in nbformat.read(ROOT / "notebooks" / "quickstart.ipynb", as_version=4).cells)
    match = re.search(r"if TINY:.*?overrides\.update\((\{.*?\})\)", source, re.S)
    assert match, "the quickstart notebook's tiny-mode overrides were not found"
    assert ast.literal_eval(match.group(1)) == TINY_TASK
