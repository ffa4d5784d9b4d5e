"""Wall-clock to reach evaluation returns: our algorithms with a preset (``--preset``) beside Brax's SAC and PPO.

Each run is a fresh subprocess given ``--budget-s`` seconds from its launch (imports, env
build and compiles included); every evaluation is recorded as (wall seconds, env steps,
return; for ours also the metrics row's learner figures: value bias, Γ, Λ, losses, α), and
the table gives, per threshold, the first wall time at which the evaluation return reached it.
Ours run through ``apaa_jax.runs.loop.train(..., time_limit_s=)`` (``--preset``, by default the library's
default, one seed);
Brax's through its own ``train`` functions with the settings of its notebooks (SAC:
``experiments/peer_brax_sac.py``'s; PPO: the humanoid settings of Brax's training notebook),
stopped from their progress callback once the budget is spent: that callback comes only at an
evaluation, so a Brax run ends at its first evaluation past the budget, which can be minutes later.
``--grace-s`` bounds that: a run still going ``--grace-s`` seconds past its budget is killed, and
its row keeps the evaluations it had printed, marked ``cut_off`` (every run then takes at most
budget + grace, so a call of N runs can be planned to fit a time limit). Brax's env gets the same MJX
line-search cap as ours (``ls_iterations`` of our runs' preset, or of ``--set``), so every run
steps the same physics at the same cost.

    python experiments/time_to_return.py --envs humanoid --runs apaa sac_t td3 brax_sac \
        --preset throughput --budget-s 600 --thresholds 1000 4000 8000 --out ttr.json

``--seeds N`` launches each run N times (seeds 0 to N-1, each a fresh process given the whole budget)
and adds a ``summary`` per task and run: per threshold the median first time over the seeds that
reached it, its range, and how many seeds reached it (``seed_summary``), printed as a table at the end.

The JSON holds every run's points, the card and the package versions (read in the runs' own
processes, so that this parent never takes the GPU); ``--plot ttr.json`` draws it as
``ttr.png`` (return against wall-clock, ``apaa_jax.analysis.plots.time_to_return_figure``), on a CPU.
Runs of one task measured in several calls are drawn together from their files, with no merged
copy: ``--plot a.json b.json --envs hopper --png ttr_hopper.png`` (``--envs`` keeps those tasks).
"""

from __future__ import annotations

import argparse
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

HERE = Path(__file__).parent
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
    sys.path.insert(0, str(HERE))
    import peer_brax_sac  # noqa: F401  (aliases jax.device_put_replicated for Brax on jax >= 0.11)
    from brax import envs

    from apaa_jax.envs import set_ls_iterations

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


def child(args) -> None:
    launched = args.launched
    import jax

    from apaa_jax.analysis.results import package_versions

    # First, so that a run killed at its deadline still names its card and versions.
    print("INFO " + json.dumps(dict(device=jax.devices()[0].device_kind, versions=package_versions())), flush=True)
    if args.child in OURS:
        points = ours(args.envs[0], args.child, args.budget_s, launched, args.set, args.preset, args.seed)
    else:
        points = brax(args.envs[0], args.child, args.budget_s, launched, args.set, args.brax_eval_every, args.preset,
                      args.seed)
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
    """The ``--set`` values of a recorded ``command`` (this script's argv): what our runs of that call
    changed from the ``fast`` preset."""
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


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=None,
                        help="tasks to run (default humanoid); with --plot, the tasks to draw (default all)")
    parser.add_argument("--runs", nargs="+", default=list(RUNS), choices=RUNS)
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--seeds", type=int, default=1,
                        help="independent launches of each run, seeds 0 to N-1, each a fresh process with its own budget; "
                             "the summary gives each threshold's median time and range over them")
    parser.add_argument("--thresholds", type=float, nargs="+", default=[1000, 4000, 8000])
    parser.add_argument("--preset", default="", help="our runs' preset (default: the library's default, "
                                                     "apaa_jax.config.DEFAULT_PRESET)")
    parser.add_argument("--set", nargs="*", default=[], help="extra key=value overrides for our runs")
    parser.add_argument("--brax-eval-every", type=int, default=500_000, metavar="STEPS",
                        help="env steps between Brax's evaluations (default 500,000: its notebooks' 200 over 100M); "
                             "a short budget needs fewer to see more than its first")
    parser.add_argument("--grace-s", type=float, default=120.0,
                        help="kill a run this long past its budget, keeping the evaluations it printed "
                             "(Brax's runs stop only at an evaluation); a negative value: never")
    parser.add_argument("--out", default="")
    parser.add_argument("--plot", nargs="+", default=[], metavar="JSON",
                        help="draw --out files (several: runs of one task from several calls) as a PNG, and exit")
    parser.add_argument("--png", default="", help="where --plot writes (default: beside its first file)")
    parser.add_argument("--child", default="", help=argparse.SUPPRESS)
    parser.add_argument("--launched", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error(f"--seeds: must be at least 1; got {args.seeds}")
    if args.child:
        child(args)
        return
    if args.plot:
        print(f"wrote {plot([Path(p) for p in args.plot], args.thresholds, args.envs, Path(args.png) if args.png else None)}")
        return
    args.envs = args.envs or ["humanoid"]
    from apaa_jax.config import DEFAULT_PRESET  # the parent never imports jax's GPU side: config is plain Python

    preset = args.preset or DEFAULT_PRESET
    results = []
    for env, run, seed in itertools.product(args.envs, args.runs, range(args.seeds)):
        cmd = [sys.executable, __file__, "--child", run, "--envs", env, "--budget-s", str(args.budget_s),
               "--launched", str(time.time()), "--brax-eval-every", str(args.brax_eval_every),
               "--preset", preset, "--seed", str(seed), "--set", *args.set]
        deadline = args.budget_s + args.grace_s if args.grace_s >= 0 else None
        child_run = _run_child(cmd, f"{env} {run} seed {seed}", deadline)
        if not (child_run.finished and child_run.returncode == 0) and not (child_run.cut_off and child_run.points):
            print(f"{env} {run} seed {seed}: failed (exit {child_run.returncode})\n{child_run.stderr[-2000:]}",
                  flush=True)
            continue
        points = child_run.points
        best = max((p["eval_return"] for p in points if p["eval_return"] == p["eval_return"]), default=None)
        row = dict(env=env, run=run, seed=seed, preset=None if run.startswith("brax") else preset,
                   budget_s=args.budget_s, best_return=best,
                   time_to={str(t): first_time(points, t) for t in args.thresholds},
                   device=child_run.info.get("device"), versions=child_run.info.get("versions"), points=points)
        if child_run.cut_off:
            row["cut_off"] = f"killed {args.grace_s:g} s past the budget (--grace-s)"
        results.append(row)
        print(json.dumps({k: v for k, v in row.items() if k not in ("points", "versions")}), flush=True)
        summary = seed_summary(results, args.thresholds)
        if args.out:
            Path(args.out).write_text(json.dumps(dict(date=time.strftime("%Y-%m-%d"), command=sys.argv,
                                                      results=results, summary=summary), indent=1))
    if results:
        print(summary_markdown(seed_summary(results, args.thresholds), args.thresholds), flush=True)


if __name__ == "__main__":
    main()
