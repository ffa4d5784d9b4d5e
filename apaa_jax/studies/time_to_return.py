"""Wall-clock to reach evaluation returns: our algorithms with a preset beside Brax's SAC and PPO
(``experiments/time_to_return.py`` is the command; its help says what a measurement is).

Each run is a fresh process (``python -m`` this module: ``child``) given ``budget_s`` seconds from its
launch, imports, env build and compiles included, that prints every evaluation as a JSON line as it
comes; the parent (``measure``) reads them (``_run_child``), kills a run still going ``grace_s`` past
its budget and keeps what it printed, and writes per run the first wall time at which the evaluation
return reached each threshold (``first_time``), with a summary over seeds (``seed_summary``,
``summary_markdown``). Ours run through ``apaa_jax.runs.loop.train(..., time_limit_s=)`` (``ours``),
Brax's through its own ``train`` functions with the settings of its notebooks (``brax``). ``plot`` draws
the files of several measurements together (``plot_results``: each call's ``--set`` a variant).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

from apaa_jax.studies.spec import child_command, child_payload

__all__ = ["OURS", "RUNS", "TimeToReturnSpec", "our_config", "our_point", "ours", "BRAX_TIMESTEPS",
           "brax_num_evals", "brax", "child", "ChildRun", "first_time", "set_overrides", "run_variant",
           "seed_summary", "summary_markdown", "plot_results", "plot", "measure"]

OURS = ("apaa", "sac", "sac_t", "td3", "ddpg")  # trained by apaa_jax with --preset
RUNS = (*OURS, "brax_sac", "brax_ppo")


class _OutOfTime(Exception):
    pass


def our_config(env: str, overrides: list[str], algo: str = "apaa", preset: str = ""):
    """Our runs' config: ``preset`` (default: the library's) on ``env`` with ``--set``'s overrides,
    unbounded in steps (the budget stops it); Brax's runs read their line-search cap from it too.
    ``--set`` spans the runs: each takes the agent keys its algorithm reads."""
    from apaa_jax.config import DEFAULT_PRESET, build_config

    return build_config(shared=[f"preset={preset or DEFAULT_PRESET}", f"env={env}", f"algo={algo}",
                                "total_steps=1000000000", *overrides])


def our_point(row: dict, wall_s: float) -> dict:
    """One evaluation of our runs as a point: wall-clock from launch, env steps, the mean eval return,
    and under ``learner`` the metrics row's other scalars (``apaa_jax.runs.loop``; means over seeds): value
    bias, losses, Q, Γ (``gate``), Λ (``lam``), k_t, log π, σ, SAC-t's α, env steps/s. The runs write no
    run directory (``write=False``), so these are what says why a curve rose or fell."""
    learner = {key: value for key, value in row.items()
               if isinstance(value, float) and key not in ("wall_s", "eval_return_mean")}
    return dict(wall_s=wall_s, env_steps=row["env_steps"], eval_return=row["eval_return_mean"], learner=learner)


def ours(env: str, algo: str, budget_s: float, launched: float, overrides: list[str], preset: str = "",
         seed: int = 0) -> list[dict]:
    from apaa_jax.runs.loop import train

    cfg = our_config(env, [f"seed={seed}", *overrides], algo, preset)
    points = []

    def record(row):
        points.append(our_point(row, time.time() - launched))
        print(json.dumps(points[-1]), flush=True)

    train(cfg, write=False, progress=False, on_epoch=record, time_limit_s=budget_s - (time.time() - launched))
    return points


BRAX_TIMESTEPS = 100_000_000  # Brax's runs are unbounded in steps too: the budget stops them


def brax_num_evals(eval_every: int) -> int:
    """Brax's ``num_evals`` for an evaluation about every ``eval_every`` env steps (Brax splits
    ``num_timesteps`` into ``num_evals - 1`` training epochs, evaluating after each and once at 0;
    500,000 gives its notebooks' 200)."""
    if eval_every <= 0:
        raise SystemExit(f"--brax-eval-every must be a positive number of env steps, got {eval_every}")
    return max(BRAX_TIMESTEPS // eval_every, 2)


def brax(env: str, which: str, budget_s: float, launched: float, overrides: list[str],
         eval_every: int = 500_000, preset: str = "", seed: int = 0) -> list[dict]:
    from brax import envs

    from apaa_jax.core.private_apis import restore_device_put_replicated
    from apaa_jax.envs import set_ls_iterations

    restore_device_put_replicated()
    points = []

    def progress(step, metrics):
        points.append(dict(wall_s=time.time() - launched, env_steps=int(step),
                           eval_return=float(metrics.get("eval/episode_reward", float("nan")))))
        print(json.dumps(points[-1]), flush=True)
        if time.time() - launched > budget_s:
            raise _OutOfTime

    environment = envs.get_environment(env, backend="mjx")
    ls_iterations = our_config(env, overrides, preset=preset).ls_iterations
    if ls_iterations:
        set_ls_iterations(environment, ls_iterations)
    try:
        if which == "brax_sac":
            from brax.training.agents.sac import train as sac
            sac.train(environment=environment, num_timesteps=BRAX_TIMESTEPS, episode_length=1000, num_envs=128,
                      num_eval_envs=128, learning_rate=6e-4, discounting=0.99, seed=seed, batch_size=512,
                      num_evals=brax_num_evals(eval_every), normalize_observations=True, min_replay_size=8192, max_replay_size=1_000_000,
                      grad_updates_per_step=32, progress_fn=progress)
        else:
            from brax.training.agents.ppo import train as ppo
            ppo.train(environment=environment, num_timesteps=BRAX_TIMESTEPS, num_evals=brax_num_evals(eval_every), reward_scaling=0.1,
                      episode_length=1000, normalize_observations=True, action_repeat=1, unroll_length=10,
                      num_minibatches=32, num_updates_per_batch=8, discounting=0.97, learning_rate=3e-4,
                      entropy_cost=1e-3, num_envs=2048, batch_size=1024, seed=seed, progress_fn=progress)
    except _OutOfTime:
        pass
    return points


def child(run: str, env: str, budget_s: float, launched: float, overrides: list[str], preset: str, seed: int,
          brax_eval_every: int) -> None:
    """One run, in a fresh process launched at ``launched``: an ``INFO`` line (card, versions), a JSON
    line per evaluation as it comes, and a ``RESULT`` line once it ends (``_run_child`` reads them)."""
    import jax

    from apaa_jax.analysis.results import package_versions

    # First, so that a run killed at its deadline still names its card and versions.
    print("INFO " + json.dumps(dict(device=jax.devices()[0].device_kind, versions=package_versions())), flush=True)
    if run in OURS:
        points = ours(env, run, budget_s, launched, overrides, preset, seed)
    else:
        points = brax(env, run, budget_s, launched, overrides, brax_eval_every, preset, seed)
    # The parent keeps the points from the lines printed as they came; this line only says the run ended.
    print("RESULT " + json.dumps(dict(evaluations=len(points))), flush=True)


def _point(line: str) -> dict | None:
    """The evaluation point a child's output line holds, or None for any other line."""
    try:
        point = json.loads(line)
    except json.JSONDecodeError:
        return None
    return point if isinstance(point, dict) and {"wall_s", "env_steps", "eval_return"} <= set(point) else None


@dataclasses.dataclass
class ChildRun:
    """What ``_run_child`` saw of one run: its exit code (negative: killed by that signal), the
    ``INFO`` line's card and versions, the evaluation points it printed, whether its ``RESULT``
    line came, whether the deadline killed it, and its standard error."""

    returncode: int
    info: dict
    points: list[dict]
    finished: bool
    cut_off: bool
    stderr: str


def _run_child(cmd: list[str], label: str, deadline_s: float | None = None) -> ChildRun:
    """Run one child, echoing each evaluation point as it comes (prefixed by ``label``), so that a
    run cut off from outside still shows what it reached; kill it once ``deadline_s`` seconds have
    passed since this call (None: no deadline). The points are those it printed, one JSON object a
    line, so a killed run keeps every evaluation it reached."""
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
        timer = threading.Timer(deadline_s, proc.kill) if deadline_s is not None else None
        if timer:
            timer.start()
        info, points, finished = {}, [], False
        try:
            for line in proc.stdout:
                if line.startswith("INFO "):
                    info = json.loads(line[len("INFO "):])
                elif line.startswith("RESULT "):
                    finished = True
                elif line.startswith("{"):
                    point = _point(line)
                    if point is not None:
                        points.append(point)
                    print(f"{label}: {line.rstrip()}", flush=True)
            returncode = proc.wait()
        finally:
            if timer:
                timer.cancel()
        cut_off = bool(timer) and not finished and returncode < 0
        err.seek(0)
        return ChildRun(returncode, info, points, finished, cut_off, err.read())


def first_time(points: list[dict], threshold: float) -> float | None:
    hits = [p["wall_s"] for p in points if p["eval_return"] == p["eval_return"] and p["eval_return"] >= threshold]
    return min(hits) if hits else None


def set_overrides(command: list[str]) -> list[str]:
    """The ``--set`` values of a recorded ``command`` (the command line ``measure`` wrote): what our runs
    of that call changed from the ``fast`` preset."""
    if "--set" not in command:
        return []
    rest = command[command.index("--set") + 1:]
    return list(itertools.takewhile(lambda arg: not arg.startswith("--"), rest))


def run_variant(run: str, overrides: list[str], preset: str | None = None) -> str:
    """What set ``run`` apart: for ours its preset where it is not the library's default (``preset=NAME``,
    from the row; rows written before runs named one ran ``fast``) and every ``--set`` override; for Brax's
    only the line-search cap (``ls_iterations``, the one key ``brax`` reads)."""
    from apaa_jax.config import DEFAULT_PRESET

    if run.startswith("brax"):
        return " ".join(o for o in overrides if o.split("=", 1)[0] == "ls_iterations")
    named = [] if (preset or "fast") == DEFAULT_PRESET else [f"preset={preset or 'fast'}"]
    return " ".join(named + list(overrides))


def seed_summary(rows: list[dict], thresholds: list[float]) -> list[dict]:
    """Per (env, run) over its seeds (independent launches): per threshold the median, lowest and highest
    first wall-clock at which a seed reached it (among the seeds that did) and the fraction of seeds that
    did; the median and range of the seeds' best returns."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["env"], row["run"]), []).append(row)
    out = []
    for (env, run), group in groups.items():
        best = sorted(r["best_return"] for r in group if r["best_return"] is not None)
        entry = dict(env=env, run=run, seeds=len(group), best_return_median=statistics.median(best) if best else None,
                     best_return_min=best[0] if best else None, best_return_max=best[-1] if best else None,
                     time_to={})
        for t in thresholds:
            hits = sorted(r["time_to"][str(t)] for r in group if r["time_to"].get(str(t)) is not None)
            entry["time_to"][str(t)] = dict(median=statistics.median(hits) if hits else None,
                                            min=hits[0] if hits else None, max=hits[-1] if hits else None,
                                            reached=f"{len(hits)}/{len(group)}")
        out.append(entry)
    return out


def summary_markdown(summary: list[dict], thresholds: list[float]) -> str:
    """``seed_summary`` as a Markdown table: per threshold the median first time [range] and the seeds that got there."""
    def cell(t):
        if t["median"] is None:
            return f"– ({t['reached']})"
        return f"{t['median']:.0f} s [{t['min']:.0f}, {t['max']:.0f}] ({t['reached']})"
    lines = ["| env | run | seeds | " + " | ".join(f"{t:,.0f}" for t in thresholds) + " | best return, median [range] |",
             "|" + "---|" * (len(thresholds) + 4)]
    for e in summary:
        best = ("–" if e["best_return_median"] is None else
                f"{e['best_return_median']:,.0f} [{e['best_return_min']:,.0f}, {e['best_return_max']:,.0f}]")
        lines.append(f"| {e['env']} | {e['run']} | {e['seeds']} | "
                     + " | ".join(cell(e["time_to"][str(t)]) for t in thresholds) + f" | {best} |")
    return "\n".join(lines) + "\n"


def plot_results(paths: list[Path], envs: list[str] | None) -> list[dict]:
    """The runs of ``paths`` (``--out`` files) on ``envs`` (all when None), in file order; each row
    carries the ``--set`` overrides of its call that reached it as ``variant`` (``run_variant``; '' for none: so
    ``sac_t`` and ``sac_t`` with ``start_pool=8`` are two lines). A task, run and variant found in
    two files, or a task in none, exits with the files named: a figure must not quietly draw one of
    two measurements, nor an empty panel."""
    results, seen = [], {}
    for path in paths:
        data = json.loads(path.read_text())
        overrides = set_overrides(data.get("command", []))
        for row in data["results"]:
            if envs is not None and row["env"] not in envs:
                continue
            variant = run_variant(row["run"], overrides, row.get("preset"))
            key = (row["env"], row["run"], variant, row.get("seed", 0))
            if key in seen:
                name = " ".join(filter(None, key[:3])) + (f" seed {key[3]}" if key[3] else "")
                raise SystemExit(f"--plot: {name} is in both {seen[key]} and {path}; give one file per measurement")
            seen[key] = path
            results.append(dict(row, variant=variant))
    drawn = {key[0] for key in seen}
    missing = [env for env in envs or () if env not in drawn]
    if missing or not results:
        raise SystemExit(f"--plot: no runs of {', '.join(missing) or 'any task'} in {', '.join(map(str, paths))}")
    return results


def plot(paths: list[Path], thresholds: list[float], envs: list[str] | None = None, png: Path | None = None) -> Path:
    """The results of ``paths`` on ``envs`` as a PNG: ``png``, or beside the first file."""
    from apaa_jax.analysis.plots import time_to_return_figure

    out = png or paths[0].with_suffix(".png")
    time_to_return_figure(plot_results(paths, envs), thresholds).savefig(out, dpi=130)
    return out


@dataclasses.dataclass(frozen=True)
class TimeToReturnSpec:
    """What a measurement is asked (``experiments/time_to_return.py``'s options of the same names): the
    tasks and runs (ours and Brax's), each launched ``seeds`` times (seeds 0 to N-1) with ``budget_s``
    seconds from its launch and killed ``grace_s`` past it (negative: never); the return thresholds; our
    runs' preset ('' the library's default) and ``--set`` overrides; Brax's evaluation period in env
    steps; the JSON file written after each run (None: none)."""

    envs: list[str]
    runs: list[str]
    seeds: int
    budget_s: float
    grace_s: float
    thresholds: list[float]
    preset: str
    sets: list[str]
    brax_eval_every: int
    out: Path | None


def measure(spec: TimeToReturnSpec, command: Sequence[str] = ()) -> list[dict]:
    """Every (task, run, seed) of ``spec`` in turn, each in a fresh process; each run's row (its points,
    first times, card and versions) printed as it ends and, with ``spec.out``, written with the summary
    over seeds, the ``git`` commit of the code and ``command`` (the command line, whose ``--set``
    ``set_overrides`` reads back); the
    summary's table printed at the end. The rows."""
    from apaa_jax.analysis.results import code_git
    from apaa_jax.config import DEFAULT_PRESET  # the parent never imports jax's GPU side: config is plain Python

    preset = spec.preset or DEFAULT_PRESET
    results = []
    for env, run, seed in itertools.product(spec.envs, spec.runs, range(spec.seeds)):
        cmd = child_command(__spec__.name, run=run, env=env, budget_s=spec.budget_s, launched=time.time(),
                            overrides=spec.sets, preset=preset, seed=seed, brax_eval_every=spec.brax_eval_every)
        deadline = spec.budget_s + spec.grace_s if spec.grace_s >= 0 else None
        child_run = _run_child(cmd, f"{env} {run} seed {seed}", deadline)
        if not (child_run.finished and child_run.returncode == 0) and not (child_run.cut_off and child_run.points):
            print(f"{env} {run} seed {seed}: failed (exit {child_run.returncode})\n{child_run.stderr[-2000:]}",
                  flush=True)
            continue
        points = child_run.points
        best = max((p["eval_return"] for p in points if p["eval_return"] == p["eval_return"]), default=None)
        row = dict(env=env, run=run, seed=seed, preset=None if run.startswith("brax") else preset,
                   budget_s=spec.budget_s, best_return=best,
                   time_to={str(t): first_time(points, t) for t in spec.thresholds},
                   device=child_run.info.get("device"), versions=child_run.info.get("versions"), points=points)
        if child_run.cut_off:
            row["cut_off"] = f"killed {spec.grace_s:g} s past the budget (--grace-s)"
        results.append(row)
        print(json.dumps({k: v for k, v in row.items() if k not in ("points", "versions")}), flush=True)
        summary = seed_summary(results, spec.thresholds)
        if spec.out:
            spec.out.write_text(json.dumps(dict(date=time.strftime("%Y-%m-%d"), command=list(command), git=code_git(),
                                                results=results, summary=summary), indent=1))
    if results:
        print(summary_markdown(seed_summary(results, spec.thresholds), spec.thresholds), flush=True)
    return results


if __name__ == "__main__":  # one run of a measurement (measure launches it): child of the JSON argument
    child(**child_payload(sys.argv[1:]))
