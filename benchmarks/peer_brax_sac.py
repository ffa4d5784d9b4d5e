"""The peer: Brax's own SAC (brax.training.agents.sac) at the settings of the project's anchors.

Humanoid (backend mjx), 128 envs, 32 gradient updates per env step, batch 512, min replay
8,192, lr 6e-4, observation normalisation. Prints launch-to-first-evaluation seconds,
Brax's own steady training env steps/s ('training/sps', evaluation excluded) and the
evaluation returns. Brax 0.14.2 calls jax.device_put_replicated, which JAX 0.11 removed:
it is aliased first (``apaa_jax.core.private_apis.restore_device_put_replicated``).

    python benchmarks/peer_brax_sac.py --env humanoid --steps 300000 --evals 6 --out peer.json
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from apaa_jax.core.private_apis import restore_device_put_replicated
from record import OUT_HELP, out_path, provenance

restore_device_put_replicated()


def run(env_name: str, steps: int, evals: int, seed: int, episode_length: int, discounting: float,
        num_envs: int = 128, updates: int = 32, batch: int = 512, min_replay: int = 8192,
        learning_rate: float = 6e-4, normalize_observations: bool = True, eval_envs: int = 128) -> dict:
    from brax import envs
    from brax.training.agents.sac import train as sac

    launched = time.time()
    env = envs.get_environment(env_name, backend="mjx")
    points = []

    def progress(step, metrics):
        points.append(dict(env_steps=int(step), wall_s=time.time() - launched,
                           eval_return=float(metrics.get("eval/episode_reward", float("nan"))),
                           training_sps=float(metrics.get("training/sps", float("nan")))))
        print(json.dumps(points[-1]), flush=True)

    sac.train(environment=env, num_timesteps=steps, episode_length=episode_length, num_envs=num_envs,
              num_eval_envs=eval_envs, learning_rate=learning_rate, discounting=discounting, seed=seed,
              batch_size=batch, num_evals=evals, normalize_observations=normalize_observations,
              min_replay_size=min_replay,
              max_replay_size=1_000_000, grad_updates_per_step=updates, progress_fn=progress)
    steady = [p["training_sps"] for p in points[2:] if p["training_sps"] == p["training_sps"]]
    return dict(peer="brax_sac", env=env_name, seed=seed, steps=steps, num_envs=num_envs,
                updates_per_step=updates, batch=batch, learning_rate=learning_rate,
                normalize_observations=normalize_observations, launch_to_first_eval_s=points[0]["wall_s"],
                steady_env_steps_per_s=max(steady) if steady else None, total_s=time.time() - launched,
                points=points)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="humanoid")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--evals", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episode-length", type=int, default=1000)
    parser.add_argument("--discounting", type=float, default=0.99)
    parser.add_argument("--num-envs", type=int, default=128)
    parser.add_argument("--updates", type=int, default=32, help="grad_updates_per_step")
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--min-replay", type=int, default=8192)
    parser.add_argument("--lr", type=float, default=6e-4)
    parser.add_argument("--eval-envs", type=int, default=128)
    parser.add_argument("--no-normalize", action="store_true", help="normalize_observations=False")
    parser.add_argument("--out", default="", help=OUT_HELP)
    args = parser.parse_args()
    print(f"device: {jax.devices()[0].device_kind}  jax {jax.__version__}", flush=True)
    result = run(args.env, args.steps, args.evals, args.seed, args.episode_length, args.discounting,
                 num_envs=args.num_envs, updates=args.updates, batch=args.batch, min_replay=args.min_replay,
                 learning_rate=args.lr, normalize_observations=not args.no_normalize, eval_envs=args.eval_envs)
    print(json.dumps({k: v for k, v in result.items() if k != "points"}), flush=True)
    with open(out_path(args.out, "peer_brax_sac"), "w") as fh:
        json.dump(dict(device=jax.devices()[0].device_kind, jax=jax.__version__, **provenance(), **result), fh,
                  indent=1)


if __name__ == "__main__":
    main()
