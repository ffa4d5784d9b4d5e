"""Use a saved run: ``load_policy(run_dir)`` and ``python -m apaa_jax.evaluate run_dir=DIR episodes=10``.

Both read ``RUN_DIR/config.yaml`` and the newest valid checkpoint (without its replay
buffers). The command prints each seed's mean return over ``episodes`` rollouts of the
policy mean, run by the trainer's own evaluation with the keys of the checkpoint's last
evaluation: with ``episodes`` equal to the run's ``eval_episodes`` it reproduces the
``eval_return`` of the checkpoint's last metrics row. Exit codes: 0 done, 2 bad arguments
or no usable checkpoint.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from apaa_jax.agents import AgentState
from apaa_jax.config.cli import arguments, asks_for_help, fail, int_argument
from apaa_jax.config import config_from_dict, parse_overrides
from apaa_jax.core.errors import ConfigError
from apaa_jax.runs.resume import restore_newest
from apaa_jax.runs.rundir import read_config
from apaa_jax.training.trainer import Trainer, build_trainer

__all__ = ["load_trained_agents", "load_policy", "run_dir_errors", "main"]

USAGE = """usage: python -m apaa_jax.evaluate run_dir=DIR [episodes=10]

Roll out the policy mean of every seed of a run's newest checkpoint and print the returns."""


@contextlib.contextmanager
def run_dir_errors():
    """Re-raise the checkpoint loaders' ConfigErrors, worded for train's ``resume`` key, as ``run_dir``'s."""
    try:
        yield
    except ConfigError as err:
        raise ConfigError("run_dir: " + str(err).removeprefix("resume: ")) from None


def load_trained_agents(run_dir: Path | str, **changes: Any) -> tuple[Trainer, AgentState, dict[str, Any]]:
    """(trainer, agent states [S], checkpoint meta) of a run's newest valid checkpoint, the trainer built from its
    config.yaml with ``changes`` (config keys) on top (``apaa_jax.analysis.results.read_run_curves`` reads its curves instead).
    A run directory that cannot be loaded raises a ConfigError naming ``run_dir``."""
    # One local device by default: a run trained over several devices (or another machine's) loads anywhere.
    one_device = {"devices": [jax.local_devices()[0].id]}
    with run_dir_errors():
        saved = read_config(run_dir)
    cfg = config_from_dict({**saved, "resume": "", **one_device}, changes)
    trainer = build_trainer(cfg)
    with run_dir_errors():
        state, meta = restore_newest(run_dir, trainer, buffer=False)
    return trainer, state.agent, meta


def load_policy(path: Path | str, seed: int = 0) -> Callable[[jax.Array], jax.Array]:
    """A jitted ``act(obs) -> action``: the deterministic policy (its mean) of seed index ``seed``.

    ``seed`` indexes the run's seeds (index i trained with seed ``cfg.seed + i``); the newest
    valid checkpoint of run directory ``path`` is used. ``obs`` is one observation [obs_size]
    or a batch [N, obs_size]; the action is in [-1, 1].
    """
    trainer, agents, _ = load_trained_agents(path)
    if not 0 <= seed < trainer.cfg.num_seeds:
        raise ValueError(f"seed: the run has seed indices 0..{trainer.cfg.num_seeds - 1}; got {seed}")
    agent = jax.tree.map(lambda x: x[seed], agents)

    @jax.jit
    def act(agent: AgentState, obs: jax.Array) -> jax.Array:
        obs = jnp.asarray(obs, jnp.float32)
        batch = obs if obs.ndim > 1 else obs[None]
        action = trainer.policy_mean(agent, batch)
        return action if obs.ndim > 1 else action[0]

    obs_size = trainer.obs_size

    def checked(obs) -> jax.Array:
        shape = np.shape(obs)
        if len(shape) not in (1, 2) or shape[-1] != obs_size:
            raise ValueError(f"obs: expected one observation of shape ({obs_size},) or a batch of shape "
                             f"(N, {obs_size}) for {trainer.cfg.env}; got shape {tuple(shape)}")
        return act(agent, obs)

    return checked


def main(argv: Sequence[str] | None = None) -> int:
    argv = arguments(argv)
    if asks_for_help(argv):
        print(USAGE)
        return 0
    try:
        args = parse_overrides(argv)
        unknown = set(args) - {"run_dir", "episodes"}
        if unknown or not args.get("run_dir"):
            raise ConfigError(f"{', '.join(sorted(unknown)) or 'run_dir'}: expected run_dir=DIR [episodes=N]")
        episodes = int_argument(args, "episodes", 10, low=1)  # checked before the run is loaded
        trainer, agents, meta = load_trained_agents(args["run_dir"], eval_episodes=episodes)
    except ConfigError as err:
        return fail(err, 2)
    cfg = trainer.cfg
    out = jax.device_get(trainer.evaluate(agents, trainer.eval_keys(meta["epoch"])))
    print(f"{args['run_dir']}: checkpoint at {meta['env_steps']:,} env steps per seed, "
          f"{cfg.eval_episodes} episodes per seed")
    for i, (mean, episodes) in enumerate(zip(out["eval_return"], out["episode_returns"])):
        print(f"seed {cfg.seed + i}: return {mean:.3f} (std {np.std(episodes):.3f})")
    print(f"mean over {cfg.num_seeds} seed(s): {float(np.mean(out['eval_return'])):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
