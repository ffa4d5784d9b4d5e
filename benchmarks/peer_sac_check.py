"""Our SAC beside Brax's own SAC: same env, same settings as far as both allow, same env steps, several seeds.

Matched settings (Brax's SAC fixes the rest): 128 envs, ``--updates`` gradient updates per
vectorised env step, batch 512, lr ``--lr`` for every network and for log α, discount 0.99,
τ 0.005, hidden 256,256, 1M replay, ``--warmup`` env steps before learning, no observation
normalisation. Our side is ``algo=sac_t`` set up as Brax's SAC is: tanh-squashed Gaussian,
learned temperature starting at α = 1 with target entropy −|A|/2, actions sampled from the
policy with no extra exploration noise. (The paper's SAC with α fixed at 0.1 is ``algo=sac``;
Brax has no fixed-α mode.) Differences that remain: Brax fills its first ``min_replay``
transitions with its initial policy, we with uniform random actions; our seeds are vmapped
in one program, Brax's run one process each.

The runs of one env are started at once (one process for our seeds, one per Brax seed,
sharing the GPU), the envs one after another: more processes at once make Brax's compiles
much slower. The wall times say little; the returns are the point.
``--workdir`` must be empty or new: our run refuses a run directory that already holds one.

    python benchmarks/peer_sac_check.py --envs hopper walker2d --seeds 3 --steps 300000 --out peer_sac.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from apaa_jax.runs.rundir import read_metrics
from record import OUT_HELP, device_in_child, out_path, provenance

HERE = Path(__file__).parent


def ours_overrides(env: str, seeds: int, steps: int, updates: int, lr: float, warmup: int, evals: int,
                   action_size: int) -> list[str]:
    return [f"env={env}", "algo=sac_t", f"num_seeds={seeds}", "num_envs=128", f"updates_per_step={updates}",
            "batch_size=512", "buffer_size=1000000", f"total_steps={steps}", f"warmup_steps={warmup}",
            f"eval_every={steps // evals}", "eval_episodes=32", "agent.squash=true", "agent.alpha=1.0",
            f"agent.target_entropy={-0.5 * action_size}", "agent.exploration_noise_std=0.0",
            f"agent.actor_lr={lr}", f"agent.critic_lr={lr}", f"agent.alpha_lr={lr}", "tensorboard=false",
            "checkpoint_every=0"]


ACTION_SIZE = {"hopper": 3, "walker2d": 6, "halfcheetah": 6, "ant": 8, "humanoid": 17}


def launch(cmd: list[str], log: Path, fraction: float) -> subprocess.Popen:
    env = {**os.environ, "XLA_PYTHON_CLIENT_MEM_FRACTION": f"{fraction:.3f}"}
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)


def last_json(path: Path) -> dict:
    for line in reversed(path.read_text().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError(f"{path} holds no result; its tail:\n" + "\n".join(path.read_text().splitlines()[-20:]))


def start_env(env: str, args, workdir: Path, fraction: float) -> list[subprocess.Popen]:
    """Our run (all seeds) and one Brax SAC run per seed of ``env``, started at once."""
    run_dir = workdir / f"ours-{env}"
    ours = launch([sys.executable, "-m", "apaa_jax.train", *ours_overrides(
        env, args.seeds, args.steps, args.updates, args.lr, args.warmup, args.evals, ACTION_SIZE[env]),
        f"run_dir={run_dir}"], workdir / f"ours-{env}.log", fraction)
    brax = [launch([sys.executable, str(HERE / "peer_brax_sac.py"), "--env", env, "--steps", str(args.steps),
                    "--evals", str(args.evals), "--seed", str(seed), "--updates", str(args.updates),
                    "--lr", str(args.lr), "--min-replay", str(args.warmup), "--no-normalize",
                    "--out", str(workdir / f"brax-{env}-{seed}.json")],
                   workdir / f"brax-{env}-{seed}.log", fraction) for seed in range(args.seeds)]
    return [ours, *brax]


def collect_env(env: str, args, workdir: Path, procs: list[subprocess.Popen], t0: float) -> dict:
    run_dir = workdir / f"ours-{env}"
    codes = [p.wait() for p in procs]
    if any(codes):
        for name in [f"ours-{env}.log", *(f"brax-{env}-{s}.log" for s in range(args.seeds))]:
            print(f"--- {name}\n" + "\n".join((workdir / name).read_text().splitlines()[-15:]), flush=True)
        raise SystemExit(f"{env}: a run failed (exit codes {codes})")
    rows = read_metrics(run_dir)
    ours_curve = dict(env_steps=[r["env_steps"] for r in rows], eval_return=[r["eval_return"] for r in rows])
    brax_runs = [json.loads((workdir / f"brax-{env}-{s}.json").read_text()) for s in range(args.seeds)]
    brax_curve = dict(env_steps=[p["env_steps"] for p in brax_runs[0]["points"]],
                      eval_return=[[run["points"][i]["eval_return"] for run in brax_runs]
                                   for i in range(len(brax_runs[0]["points"]))])
    final_ours = np.asarray(ours_curve["eval_return"][-1])
    final_brax = np.asarray(brax_curve["eval_return"][-1])
    return dict(env=env, seeds=args.seeds, steps=args.steps, wall_s=time.time() - t0,
                ours=dict(**ours_curve, final_mean=float(final_ours.mean()), final_std=float(final_ours.std(ddof=1))),
                brax=dict(**brax_curve, final_mean=float(final_brax.mean()), final_std=float(final_brax.std(ddof=1))),
                ours_overrides=ours_overrides(env, args.seeds, args.steps, args.updates, args.lr, args.warmup,
                                              args.evals, ACTION_SIZE[env]))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["hopper", "walker2d"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--evals", type=int, default=6)
    parser.add_argument("--updates", type=int, default=32)
    parser.add_argument("--lr", type=float, default=6e-4)
    parser.add_argument("--warmup", type=int, default=8192)
    parser.add_argument("--mem", type=float, default=0.9, help="GPU memory fraction shared by the runs of one env")
    parser.add_argument("--workdir", default="")
    parser.add_argument("--out", default="", help=OUT_HELP)
    args = parser.parse_args()
    unknown = [env for env in args.envs if env not in ACTION_SIZE]
    if unknown:
        parser.error(f"--envs: unknown {', '.join(unknown)}; allowed: {', '.join(ACTION_SIZE)}")
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="peer-sac-"))
    if workdir.is_dir() and any(workdir.iterdir()):
        parser.error(f"--workdir: {workdir} is not empty (an earlier check's runs are there); give a new one")
    workdir.mkdir(parents=True, exist_ok=True)
    # the runs hold the GPU, this process never does: a fresh one names the card of the default --out
    out = out_path(args.out, "peer_sac_check", device=None if args.out else device_in_child())
    fraction = args.mem / (args.seeds + 1)
    results = []
    for env in args.envs:
        t0 = time.time()
        results.append(collect_env(env, args, workdir, start_env(env, args, workdir, fraction), t0))
        r = results[-1]
        print(f"{env}: ours (sac_t matched) {r['ours']['final_mean']:.0f} ± {r['ours']['final_std']:.0f}   "
              f"Brax SAC {r['brax']['final_mean']:.0f} ± {r['brax']['final_std']:.0f}   "
              f"({args.seeds} seeds, {args.steps:,} steps, mean ± sd of the final evaluation)", flush=True)
        out.write_text(json.dumps(dict(**provenance(), results=results), indent=1))


if __name__ == "__main__":
    main()
