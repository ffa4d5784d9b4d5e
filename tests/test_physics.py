"""``physics=warp``: MJX's Warp implementation against its JAX one, and a training run on it.

Each task is rolled out by both implementations from the same resets with the same uniform random
actions, 2 seeds × 2 envs (two vmapped axes, stepped by one MuJoCo Warp call of 4 worlds) for 32
steps with 16-step episodes (auto-reset mid-rollout). Warp compiles its kernels for the CPU here
(about a minute the first time, then cached in ~/.cache/warp); each task is built and rolled out
once per module.

Measured on a CPU (warp-lang 1.19 and 1.20): hopper at its own settings, next observations within
1e-5 of each other over 30 steps, rewards within 1e-6. Brax's ant and humanoid solve with one
Newton iteration of four line-search steps, and once the ant touches the ground the two
implementations' truncated solves part (0.05 in a joint velocity at the first contacts, chaotic
after: 0.4 to 14 over 30 steps; the humanoid's part at the first step). With the solver converged
(100 iterations of 50 line-search steps) they agree again: the ant's next observations (of
magnitude ~10) within 1e-4 over the first 8 steps of an episode, a drift of 2e-5 at its start
that float32 rounding and the ant's chaotic contacts double about every two steps, to 0.045 by
its 16th step (rewards within 0.005); the humanoid's within 3e-4 over 30 steps. The tests hold
hopper at its own settings to 10× its drift, and the converged ant to 10× its first half's and
4× its whole episode's.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from apaa_jax.envs.physics import warp_missing
from apaa_jax.core.private_apis import warp_impl

pytestmark = pytest.mark.skipif(warp_missing() is not None, reason=f"{warp_missing()}")

SEEDS, ENVS, STEPS, EPISODE = 2, 2, 32, 16
CONVERGED = {"opt.iterations": 100, "opt.ls_iterations": 50}


@functools.cache
def rollouts(name: str, converged: bool) -> dict:
    """Both implementations' ``random_rollout`` of ``name``, on the host, by physics."""
    from apaa_jax.envs import make_env
    from apaa_jax.core.testing import random_rollout

    out = {}
    for physics in ("jax", "warp"):
        env = make_env(name, episode_length=EPISODE, physics=physics)
        if converged:
            env.env.sys = env.env.sys.tree_replace(CONVERGED)
        out[physics] = jax.device_get(random_rollout(env, (SEEDS, ENVS), STEPS, jax.random.PRNGKey(0)))
    return out


def _compare(name: str, converged: bool, early_atol: float, obs_atol: float, reward_atol: float) -> None:
    """Resets equal; next observations within ``early_atol`` over the first half of each episode and
    ``obs_atol`` over all of it, rewards within ``reward_atol``, the same terminations and truncations,
    and no constraint or contact that MuJoCo Warp had no room for."""
    from mujoco.mjx import warp as mjx_warp

    (reset_r, ref, _), (reset_w, warp, final) = rollouts(name, converged)["jax"], rollouts(name, converged)["warp"]
    np.testing.assert_allclose(reset_w, reset_r, atol=1e-6)  # the same resets, quaternions normalised alike
    drift = np.abs(warp.next_obs - ref.next_obs).max(axis=(1, 2, 3))
    early = np.arange(STEPS) % EPISODE < EPISODE // 2
    assert drift[early].max() < early_atol and drift.max() < obs_atol, drift
    assert np.abs(warp.reward - ref.reward).max() < reward_atol
    np.testing.assert_array_equal(warp.terminal, ref.terminal)
    np.testing.assert_array_equal(warp.truncated, ref.truncated)
    assert ref.truncated.sum() > 0  # episodes reached the time limit and restarted within the rollout
    types = mjx_warp.mjwp_types.OverflowType
    lost = int(types.NEFC | types.BROADPHASE | types.NARROWPHASE)  # constraints or contacts dropped
    assert not np.bitwise_or.reduce(warp_impl(final.sim.pipeline_state)["overflow"].ravel()) & lost


def test_hopper_steps_alike_on_both_implementations():
    _compare("hopper", converged=False, early_atol=1e-4, obs_atol=1e-4, reward_atol=1e-5)


def test_ant_with_its_contacts_steps_alike_on_both_implementations_with_the_solver_converged():
    _compare("ant", converged=True, early_atol=1e-3, obs_atol=0.2, reward_atol=0.05)


def test_a_training_run_on_warp_completes_and_resumes_bit_identically(tmp_path):
    """The tiny hopper run (conftest's, with a start pool) on Warp: through the CLI uninterrupted, and
    in this process stopped after its first epoch and resumed; the two end with the same rows and
    bit for bit the same state."""
    import os
    import subprocess
    import sys

    from apaa_jax.runs import resume
    from apaa_jax.config import build_config
    from apaa_jax.runs.loop import train
    from conftest import TINY_TASK
    from test_checkpoint import assert_same_arrays, rows

    overrides = {**TINY_TASK, "env": "hopper", "physics": "warp", "start_pool": 2}
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    proc = subprocess.run([sys.executable, "-m", "apaa_jax.train", *(f"{k}={v}" for k, v in overrides.items()),
                           f"run_dir={whole}"], env={**os.environ, "JAX_PLATFORMS": "cpu"}, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = train(build_config(overrides), run_dir=parts, progress=False, time_limit_s=0.0)
    assert not first.finished and len(first.rows) == 1
    resumed = train(resume.resume_config({"resume": str(parts)}), progress=False)
    assert resumed.finished and rows(parts) == rows(whole)
    assert_same_arrays(*(resume.restore_newest(run_dir, resumed.trainer)[0] for run_dir in (whole, parts)))
