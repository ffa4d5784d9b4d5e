"""MJX step cost per vectorised step, with the solver settings each task runs with.

    python experiments/bench_env_step.py --envs hopper walker2d humanoid --num-envs 10 --out step.json

Random actions in ``--num-envs`` envs with auto-reset, a jitted ``lax.scan`` of ``--steps``
steps, best of 3 timed calls after a compiling one. Prints MJX's effective solver iterations
and line-search iterations (Brax overrides humanoid's to 1 and 4; hopper and walker2d keep
their XML's 4 and MuJoCo's default 50): at 1 env per seed the step is latency bound and each
solver ``while`` iteration counts.
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from apaa_jax.envs import make_env


def time_steps(name: str, num_envs: int, steps: int) -> dict:
    env = make_env(name)

    @jax.jit
    def rollout(key):
        state = env.reset(jax.random.split(key, num_envs))

        def body(state, k):
            action = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            state, transition, _ = env.step(state, action)
            return state, transition.reward
        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    t0 = time.perf_counter()
    jax.block_until_ready(rollout(jax.random.PRNGKey(0)))
    first = time.perf_counter() - t0
    best = float("inf")
    for i in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(rollout(jax.random.PRNGKey(i + 1)))
        best = min(best, time.perf_counter() - t0)
    opt = env.env.sys.opt
    return dict(env=name, num_envs=num_envs, steps=steps, compile_and_first_s=round(first, 2),
                ms_per_step=round(best / steps * 1e3, 3), solver_iterations=int(opt.iterations),
                ls_iterations=int(opt.ls_iterations), n_frames=int(env.env._n_frames))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "humanoid"])
    p.add_argument("--num-envs", type=int, default=10)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--out", default="")
    args = p.parse_args()
    rows = []
    for name in args.envs:
        rows.append(time_steps(name, args.num_envs, args.steps))
        print(json.dumps(rows[-1]), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(device=str(jax.devices()[0].device_kind), jax=jax.__version__, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
