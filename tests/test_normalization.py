"""Observation normalisation: the running statistics are the exact mean and variance of what was
collected, and with the option on the learner sees standardised observations."""

import jax
import jax.numpy as jnp
import numpy as np

from apaa_jax.core import normalization
from apaa_jax.agents.common import observe
from apaa_jax.config import build_config
from apaa_jax.training.trainer import build_trainer

from conftest import TINY


def test_running_stats_equal_the_mean_and_variance_of_all_batches():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)).astype(np.float32) for n in (1, 7, 32, 5)]
    stats = normalization.init_stats(4)
    for b in batches:
        stats = normalization.update_stats(stats, jnp.asarray(b))
    data = np.concatenate(batches)
    assert float(stats.count) == len(data)
    np.testing.assert_allclose(stats.mean, data.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(stats.m2 / stats.count, data.var(axis=0), rtol=1e-4)
    z = np.asarray(normalization.normalize(stats, jnp.asarray(data)))
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-4)
    np.testing.assert_allclose(z.std(axis=0), 1.0, rtol=1e-4)


def test_normalize_is_the_identity_before_any_data():
    x = jnp.arange(6.0).reshape(2, 3)
    np.testing.assert_array_equal(normalization.normalize(normalization.init_stats(3), x), x)


def test_trainer_records_every_observation_it_acted_on():
    cfg = build_config({**TINY, "num_seeds": 2, "num_envs": 3, "total_steps": 300, "warmup_steps": 150,
                        "eval_every": 300, "agent.normalize_observations": True})
    trainer = build_trainer(cfg)
    state, _ = trainer.run_epoch(trainer.init())
    stats = state.agent.obs_stats
    obs = np.asarray(state.buffer.data.obs[:, : cfg.steps_per_epoch])  # every obs acted on, per seed
    np.testing.assert_array_equal(stats.count, [cfg.steps_per_epoch] * 2)
    np.testing.assert_allclose(stats.mean, obs.mean(axis=1), rtol=1e-4, atol=1e-5)
    seen = jax.vmap(observe)(state.agent, jnp.asarray(obs))
    np.testing.assert_allclose(np.asarray(seen).mean(axis=1), 0.0, atol=1e-3)


def test_statistics_stay_untouched_when_off():
    cfg = build_config({**TINY, "total_steps": 200, "warmup_steps": 100, "eval_every": 200})
    trainer = build_trainer(cfg)
    state, _ = trainer.run_epoch(trainer.init())
    assert float(state.agent.obs_stats.count[0]) == 0.0
    obs = state.buffer.data.obs[:, :5]
    np.testing.assert_array_equal(jax.vmap(observe)(state.agent, obs), obs)
