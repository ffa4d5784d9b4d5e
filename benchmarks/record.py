"""What a benchmark of this folder records beside its figures, and where its JSON goes by default.

Each script's ``--out`` (``OUT_HELP``) defaults to ``results/bench/<date>-<card>/<script>.json`` under the
current directory: ``apaa_jax.analysis.layout.bench_folder`` of today (UTC) and this machine's card, the
folder BENCHMARKS.md cites raw files from (run from the repository root, the repository's ``results/``).
``out_path`` resolves it when the script first writes, after it has measured: naming the card asks JAX
for the first device, which a script must not do before it means to hold the GPU (bench_train's startup
part launches its processes first). A script that leaves the GPU to child processes (peer_sac_check)
names the card from one (``device_in_child``) before it starts them.

``provenance()`` is what every JSON records of the code that measured: its ``git`` commit
(``apaa_jax.analysis.results.code_git``, as a results cell records it) and the package ``versions``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from apaa_jax.analysis import layout, results

__all__ = ["OUT_HELP", "out_path", "provenance", "device_in_child"]

OUT_HELP = "the JSON to write (default: results/bench/<date>-<card>/<script>.json in the current directory)"


def out_path(out: str | Path | None, script: str, device: str | None = None) -> Path:
    """``out`` if given, else ``script``'s JSON in today's bench folder of the card of ``device``
    (``results.device_name()``'s text; default: this process's first device); its folder is made."""
    if out:
        path = Path(out)
    else:
        card = layout.card_label(device or results.device_name())
        path = layout.bench_folder(layout.ROOT, card=card) / f"{script}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def provenance() -> dict[str, Any]:
    """The ``git`` commit of the code (None outside a checkout) and the package ``versions``."""
    return dict(git=results.code_git(), versions=results.package_versions())


def device_in_child() -> str:
    """``results.device_name()`` as a fresh process sees it (no memory preallocated), so that this process
    never holds the GPU."""
    environ = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    proc = subprocess.run([sys.executable, "-c", "from apaa_jax.analysis.results import device_name; "
                           "print(device_name())"], capture_output=True, text=True, env=environ, timeout=300)
    if proc.returncode:
        said = proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"]
        raise SystemExit(f"naming this machine's card failed: {said[-1]}")
    return proc.stdout.strip().splitlines()[-1]
