"""What the buffer-state value bias (``buffer_bias=true``) costs: seconds per evaluation, beside the
evaluation episodes' own, and what the reservoir adds to a training epoch.

For each algorithm: a run of ``--env`` with the reservoir of ``--states`` pairs per seed, trained
one epoch of ``--steps`` env steps (the reservoir filled with visited states), then ``--repeats``
calls of ``Trainer.buffer_bias`` and of ``Trainer.evaluate`` (the evaluation episodes), the best
of each after a first call that compiles it; and the epoch's best seconds with the reservoir and
without it (``--repeats`` epochs each after the first). One JSON row per algorithm.

    python benchmarks/bench_buffer_bias.py --env hopper --algos apaa td3 --states 1000 --out bias.json
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from apaa_jax.analysis import results
from apaa_jax.config import build_config
from apaa_jax.training.trainer import build_trainer, rollout_policies
from apaa_jax.training.value_bias import discount_horizon
from record import out_path, provenance


def _best(call, repeats: int) -> tuple[float, float]:
    """(seconds of the first call, compile included; best seconds of ``repeats`` more)."""
    t0 = time.perf_counter()
    jax.block_until_ready(call())
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        best = min(best, time.perf_counter() - t0)
    return first, best


def bench(env: str, algo: str, states: int, seeds: int, num_envs: int, steps: int, eval_episodes: int,
          repeats: int, overrides: dict) -> dict:
    settings = dict(preset="none", env=env, algo=algo, num_seeds=seeds, num_envs=num_envs, total_steps=steps,
                    warmup_steps=steps // 2, eval_every=steps, eval_episodes=eval_episodes, buffer_size=steps,
                    batch_size=64, tensorboard=False, **overrides)
    row = dict(env=env, algo=algo, states=states, seeds=seeds, num_envs=num_envs, eval_episodes=eval_episodes,
               set=overrides, device=results.device_name(), jax=jax.__version__)
    for on in (False, True):
        cfg = build_config({**settings, "buffer_bias": on, "buffer_bias_states": states})
        trainer = build_trainer(cfg)
        state = trainer.init()
        holder = {"state": state}

        def epoch():
            holder["state"], summary = trainer.run_epoch(holder["state"])
            return summary

        first, best = _best(epoch, repeats)
        key = "with_reservoir" if on else "without_reservoir"
        row[f"epoch_first_s_{key}"], row[f"epoch_s_{key}"] = round(first, 3), round(best, 4)
    state = holder["state"]
    row["horizon"] = discount_horizon(cfg.agent.discount)
    row["rollouts_per_state"] = len(rollout_policies(trainer.agent))  # the policy mean, and a sample if stochastic
    keys = trainer.eval_keys(0)
    row["buffer_bias_first_s"], row["buffer_bias_s"] = _best(
        lambda: trainer.buffer_bias(state.agent, state.reservoir, keys), repeats)
    row["evaluate_first_s"], row["evaluate_s"] = _best(lambda: trainer.evaluate(state.agent, keys), repeats)
    row["env_steps_per_buffer_bias"] = seeds * states * row["horizon"] * row["rollouts_per_state"]
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="pendulum")
    p.add_argument("--algos", nargs="+", default=["apaa", "td3"])
    p.add_argument("--states", type=int, default=1000, help="buffer_bias_states, K")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--steps", type=int, default=2000, help="env steps per seed of the epoch that fills the reservoir")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="more config overrides")
    p.add_argument("--out", default=None,
                   help="the JSON-lines file the rows are appended to (default: "
                        "results/bench/<date>-<card>/bench_buffer_bias.json in the current directory)")
    args = p.parse_args()
    overrides = dict(item.split("=", 1) for item in args.set)
    for algo in args.algos:
        row = bench(args.env, algo, args.states, args.seeds, args.num_envs, args.steps, args.eval_episodes,
                    args.repeats, overrides)
        print(json.dumps(row), flush=True)
        with open(out_path(args.out, "bench_buffer_bias"), "a") as fh:
            fh.write(json.dumps(dict(row, **provenance())) + "\n")


if __name__ == "__main__":
    main()
