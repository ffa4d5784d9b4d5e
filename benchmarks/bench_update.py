"""Bare update throughput: a scan of N jitted updates, vmapped over S seeds, no env, no sampling.

Humanoid sizes by default (obs 244, act 17, batch 256), to compare with the update floor in
the project's anchors. Prints one row per seed count and writes them as JSON (``--out``, ``record.py``).

    python benchmarks/bench_update.py --seeds 1 10 60 --updates 2000 --out update.json
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from apaa_jax.agents.agent_config import LearnerConfig
from apaa_jax.agents import algorithm, get_agent
from apaa_jax.core.testing import random_transitions
from record import OUT_HELP, out_path, provenance


def bench_update(seeds: int, updates: int, obs_size: int = 244, action_size: int = 17, batch: int = 256,
                 algo: str = "apaa", config: LearnerConfig | None = None, repeats: int = 3) -> dict:
    """Sequential updates/s and seed-updates/s of ``updates`` scanned updates over ``seeds`` seeds;
    ``config`` defaults to the algorithm's config class's defaults."""
    agent = get_agent(algo)
    config = config or algorithm(algo).config()
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    state = jax.vmap(lambda k: agent.init(k, obs_size, action_size, config))(keys)
    batches = jax.vmap(lambda k: random_transitions(k, batch, obs_size, action_size, terminal_rate=0.0))(keys)

    @jax.jit
    def run(state, key):
        def body(state, k):
            state, metrics = jax.vmap(agent.update)(state, batches, jax.random.split(k, seeds))
            return state, metrics["critic_loss"]
        return jax.lax.scan(body, state, jax.random.split(key, updates))

    t0 = time.perf_counter()
    state, _ = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))
    compile_s = time.perf_counter() - t0
    state, _ = jax.block_until_ready(run(state, jax.random.PRNGKey(2)))  # second call: no retrace
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(run(state, jax.random.PRNGKey(3 + r)))
        best = min(best, time.perf_counter() - t0)
    return dict(algo=algo, seeds=seeds, updates=updates, batch=batch, obs_size=obs_size, action_size=action_size,
                first_call_s=round(compile_s, 2), updates_per_s=updates / best,
                seed_updates_per_s=seeds * updates / best)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 10, 60])
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--algo", default="apaa")
    parser.add_argument("--out", default="", help=OUT_HELP)
    args = parser.parse_args()
    rows = []
    print(f"device: {jax.devices()[0].device_kind}  jax {jax.__version__}")
    print(f"{'algo':<6} {'seeds':>5} {'updates/s':>12} {'seed-updates/s':>15} {'first call s':>13}")
    for s in args.seeds:
        row = bench_update(s, args.updates, batch=args.batch, algo=args.algo)
        rows.append(row)
        print(f"{row['algo']:<6} {s:>5} {row['updates_per_s']:>12,.0f} {row['seed_updates_per_s']:>15,.0f} "
              f"{row['first_call_s']:>13.1f}", flush=True)
    with open(out_path(args.out, "bench_update"), "w") as fh:
        json.dump(dict(device=jax.devices()[0].device_kind, jax=jax.__version__, **provenance(), rows=rows), fh, indent=1)


if __name__ == "__main__":
    main()
