"""MJX step cost per vectorised step, with the solver settings each task runs with, what a
lower line-search cap (``ls_iterations=``) saves and changes, and MJX's two implementations
(``physics=``) side by side.

    python benchmarks/bench_env_step.py --envs hopper walker2d humanoid --num-envs 10 \
        --ls-iterations 0 8 4 --out step.json
    python benchmarks/bench_env_step.py --envs hopper walker2d halfcheetah ant humanoid \
        --num-envs 1 128 4096 --physics jax warp --out step_warp.json

Random actions in ``--num-envs`` envs with auto-reset, a jitted ``lax.scan`` of ``--steps``
steps, best of 3 timed calls after a compiling one, for every ``--ls-iterations`` value
(0 = the task's own: Brax sets ant's and humanoid's solver to 1 iteration and 4 line-search steps;
hopper, walker2d and halfcheetah keep their XML's 4 iterations and MuJoCo's default 50). MJX's line search
is a ``scan`` of that many steps, every one computed for every env under ``vmap``, so at 1 env
per seed the cap sets the step's cost.

For a capped setting the row also gives its deviation from the task's own: along a rollout of
the task's own physics, each state is stepped once more with the cap, and the largest
difference of the next observation (absolute, and relative to the observation's largest
entry) and of the reward is reported over all steps and envs. A cap the line search never
reaches gives 0.

Every row is timed for each ``--physics`` (jax, MJX's own implementation; warp, MuJoCo Warp:
``apaa_jax.envs.physics``) at each ``--num-envs``, with its env steps per second. With both physics,
the JSON's ``drift`` rows give, per task and cap, how far the two part along random rollouts:
both step ``--drift-envs`` envs from the same resets with the same actions for ``--drift-steps``
steps (auto-reset at the task's own time limit), and each step's largest absolute difference of
the next observation and of the reward over the envs is listed.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from apaa_jax.envs import make_env
from apaa_jax.core.private_apis import brax_n_frames
from apaa_jax.core.testing import random_rollout, step_deviations
from record import OUT_HELP, out_path, provenance


def _best_time(fn, *, repeats: int = 3) -> tuple[float, float]:
    """(seconds of the compiling call, best seconds of ``repeats`` calls after it)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(jax.random.PRNGKey(0)))
    first = time.perf_counter() - t0
    best = float("inf")
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(jax.random.PRNGKey(i + 1)))
        best = min(best, time.perf_counter() - t0)
    return first, best


def _random_actions(key, env, num_envs):
    return jax.random.uniform(key, (num_envs, env.action_size), minval=-1.0, maxval=1.0)


def time_steps(name: str, num_envs: int, steps: int, ls_iterations: int, physics: str = "jax") -> dict:
    env = make_env(name, ls_iterations=ls_iterations, physics=physics)

    @jax.jit
    def rollout(key):
        state = env.reset(jax.random.split(key, num_envs))

        def body(state, k):
            state, transition, _ = env.step(state, _random_actions(k, env, num_envs))
            return state, transition.reward
        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    first, best = _best_time(rollout)
    opt = env.env.sys.opt
    return dict(env=name, physics=physics, num_envs=num_envs, steps=steps, compile_and_first_s=round(first, 2),
                ms_per_step=round(best / steps * 1e3, 3), env_steps_per_s=round(num_envs * steps / best),
                solver_iterations=int(opt.iterations),
                ls_iterations=int(opt.ls_iterations), n_frames=brax_n_frames(env.env))


def deviation(name: str, num_envs: int, steps: int, ls_iterations: int) -> dict:
    """Largest one-step difference between the capped physics and the task's own (module docstring)."""
    own, capped = make_env(name), make_env(name, ls_iterations=ls_iterations)
    d = jax.device_get(step_deviations(own, [capped], num_envs, steps, jax.random.PRNGKey(0)))
    relative = d["obs"][:, 0] / np.maximum(d["obs_scale"], 1e-6)
    return dict(max_obs_deviation=float(d["obs"].max()), max_relative_obs_deviation=float(relative.max()),
                max_reward_deviation=float(d["reward"].max()))


def physics_drift(name: str, num_envs: int, steps: int, ls_iterations: int) -> dict:
    """Per step, the largest difference of the next observation and of the reward between the two
    physics along the same random rollout (module docstring)."""
    jax_env, warp_env = (make_env(name, ls_iterations=ls_iterations, physics=p) for p in ("jax", "warp"))
    (reset_j, ref, _), (reset_w, warp, _) = (
        jax.device_get(random_rollout(env, (num_envs,), steps, jax.random.PRNGKey(0))) for env in (jax_env, warp_env))
    obs = np.abs(warp.next_obs - ref.next_obs).max(axis=(1, 2))
    reward = np.abs(warp.reward - ref.reward).max(axis=1)
    return dict(env=name, ls_iterations=ls_iterations, num_envs=num_envs, steps=steps,
                max_reset_obs_difference=float(np.abs(reset_w - reset_j).max()),
                max_obs_drift=float(obs.max()), max_reward_drift=float(reward.max()),
                max_obs_drift_per_step=[float(x) for x in obs], max_reward_drift_per_step=[float(x) for x in reward],
                episodes_ended_alike=bool(np.array_equal(warp.terminal, ref.terminal)
                                          and np.array_equal(warp.truncated, ref.truncated)))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "humanoid"])
    p.add_argument("--num-envs", type=int, nargs="+", default=[10])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--ls-iterations", type=int, nargs="+", default=[0],
                   help="line-search caps to time (0 = the task's own)")
    p.add_argument("--physics", nargs="+", default=["jax"], choices=["jax", "warp"],
                   help="MJX implementations to time (both: also their drift)")
    p.add_argument("--drift-envs", type=int, default=4)
    p.add_argument("--drift-steps", type=int, default=100)
    p.add_argument("--out", default="", help=OUT_HELP)
    args = p.parse_args()
    rows, drift = [], []
    for name in args.envs:
        for ls in args.ls_iterations:
            for physics in args.physics:
                for num_envs in args.num_envs:
                    row = time_steps(name, num_envs, args.steps, ls, physics)
                    if ls and physics == "jax":  # the cap's deviation from the task's own, on MJX's JAX implementation
                        row.update(deviation(name, num_envs, args.steps, ls))
                    rows.append(row)
                    print(json.dumps(rows[-1]), flush=True)
            if {"jax", "warp"} <= set(args.physics):
                drift.append(physics_drift(name, args.drift_envs, args.drift_steps, ls))
                print(json.dumps({k: v for k, v in drift[-1].items() if not k.endswith("_per_step")}), flush=True)
    with open(out_path(args.out, "bench_env_step"), "w") as f:
        json.dump(dict(device=str(jax.devices()[0].device_kind), jax=jax.__version__, **provenance(), rows=rows,
                       drift=drift), f, indent=1)


if __name__ == "__main__":
    main()
