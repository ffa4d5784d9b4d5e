"""Every notebook in notebooks/ runs top to bottom on a CPU in tiny mode, and is committed without outputs.

Tiny mode is the environment variable ``APAA_NOTEBOOK_TINY=1``, which each notebook reads to
shrink its budget. The kernel is this interpreter, with this checkout first on its path, and
runs in a temporary directory, so nothing is written into the repository. It inherits the
session's persistent XLA cache (conftest), which the tests share.
"""

from __future__ import annotations

import ast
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
    if path.name == "quickstart.ipynb":
        assert (tmp_path / "policy.html").stat().st_size > 0


def test_the_quickstart_tiny_mode_trains_the_tests_tiny_hopper():
    """CI compiles the tiny hopper once for the notebook, test_tasks and test_render (conftest's
    TINY_TASK) only while the notebook's tiny overrides are exactly those."""
    from conftest import TINY_TASK

    source = "\n".join(cell.source for cell in nbformat.read(ROOT / "notebooks" / "quickstart.ipynb", as_version=4).cells)
    match = re.search(r"if TINY:.*?overrides\.update\((\{.*?\})\)", source, re.S)
    assert match, "the quickstart notebook's tiny-mode overrides were not found"
    assert ast.literal_eval(match.group(1)) == TINY_TASK
