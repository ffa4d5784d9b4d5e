"""Config variants of one task trained side by side in one program, compared per env step
(``experiments/compare_variants.py`` is the command; its help says why a cohort is the comparison).

``variant_configs``: one config per variant (the preset, the common ``--set``, then its own overrides);
``compare``: the variants as the members of one cohort (``apaa_jax.runs.loop.train_cohort``), each a
normal, resumable run directory, exported (``apaa_jax.analysis.results``) into the results folder's
``bench/<date>-<card>/<name>/`` (``apaa_jax.analysis.layout.bench_folder``: the day and the card of the export)
and summarised (``table``, ``summary.json`` beside the variants' folders).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from apaa_jax.analysis import layout, results
from apaa_jax.config import ConfigError, build_config, parse_overrides
from apaa_jax.config.cli import fail
from apaa_jax.runs import rundir

__all__ = ["VariantsSpec", "variant_configs", "table", "compare"]


@dataclasses.dataclass(frozen=True)
class VariantsSpec:
    """What a comparison is asked (``experiments/compare_variants.py``'s options of the same names): the
    task, the preset (None: the library's) and ``--set`` overrides of every variant, the variants (each
    its label, then its own ``KEY=VALUE`` overrides), the comparison's name (``runs_root/name``,
    ``results_root/bench/<date>-<card>/name``) and its wall-clock budget (None: none)."""

    env: str
    preset: str | None
    sets: list[str]
    variants: list[list[str]]
    name: str
    time_limit: float | None
    runs_root: Path
    results_root: Path

    @property
    def labels(self) -> list[str]:
        return [label for label, *_ in self.variants]


def variant_configs(spec: VariantsSpec) -> list:
    """One ``TrainConfig`` per variant: preset, then the common ``--set`` (each variant takes the agent keys
    its algorithm reads), then the variant's own."""
    base = {"env": spec.env, **({"preset": spec.preset} if spec.preset else {}), **parse_overrides(spec.sets)}
    cfgs = []
    for label, *sets in spec.variants:
        try:
            cfgs.append(build_config(parse_overrides(sets), shared=base))
        except ConfigError as err:
            raise ConfigError(f"variant {label}: {err}") from None
    return cfgs


def table(cells: dict[str, results.CellResult]) -> str:
    """Mean eval return of each variant (columns) at each evaluation (rows)."""
    labels = list(cells)
    width = max(12, *(len(label) + 2 for label in labels))
    steps = sorted({int(s) for c in cells.values() for s in c.env_steps})
    lines = ["env steps".rjust(12) + "".join(label.rjust(width) for label in labels)]
    for step in steps:
        row = f"{step:>12,}"
        for c in cells.values():
            hit = [i for i, s in enumerate(c.env_steps) if int(s) == step]
            row += (f"{c.eval_return[:, hit[0]].mean():>{width},.1f}" if hit else " " * (width - 1) + "-")
        lines.append(row)
    return "\n".join(lines)


def compare(spec: VariantsSpec) -> int:
    """Train (or continue) the variants as one cohort, export each, print the table and write
    ``summary.json``; the exit code: 0 all done, 2 bad input (nothing run or written), 3 a non-finite
    value stopped them, 75 stopped by the time limit at a checkpoint."""
    try:
        cfgs = variant_configs(spec)
    except ConfigError as err:
        return fail(err, 2)
    from apaa_jax.runs.checkpoint import has_checkpoint
    from apaa_jax.runs.loop import NonFiniteError, train_cohort
    from apaa_jax.runs.resume import check_same_config, runs_in_dirs

    labels = spec.labels
    run_dirs = [spec.runs_root / spec.name / label for label in labels]
    resume = [has_checkpoint(d) for d in run_dirs]
    if any(resume) and not all(resume):
        return fail(f"--variant: all variants or none continue a checkpoint; these have one: "
                    f"{[label for label, r in zip(labels, resume) if r]} (use another --name)", 2)
    try:
        for label, cfg, d, r in zip(labels, cfgs, run_dirs, resume):
            if r:
                check_same_config(d, cfg, f"--variant {label}")
    except ConfigError as err:
        return fail(err, 2)
    cohort_cfgs, cohort_dirs = runs_in_dirs(cfgs, run_dirs, resume=all(resume))
    started, code = time.perf_counter(), 0
    try:
        done = train_cohort(cohort_cfgs, run_dirs=cohort_dirs, time_limit_s=spec.time_limit)
        code = 0 if all(r.finished for r in done) else 75
    except ConfigError as err:
        return fail(err, 2)
    except NonFiniteError as err:
        code = fail(err, 3)
    device = results.device_name()
    folder = layout.bench_folder(spec.results_root, card=layout.card_label(device)) / spec.name
    cells = {}
    for label, run_dir in zip(labels, run_dirs):
        if rundir.read_metrics(run_dir):
            cells[label] = results.export_run(run_dir, folder / label, grid=spec.name, device=device)
    print(table(cells))
    summary = dict(env=spec.env, preset=spec.preset, sets=spec.sets, device=device, versions=results.package_versions(),
                   seconds=round(time.perf_counter() - started, 1),
                   variants={label: dict(overrides=sets, env_steps=cells[label].env_steps.tolist(),
                                         eval_return_mean=cells[label].eval_return.mean(axis=0).round(1).tolist(),
                                         wall_s=cells[label].wall_s.round(1).tolist())
                             for label, *sets in spec.variants if label in cells})
    path = folder / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1))
    print(f"wrote {path}")
    return code
