"""The ring buffer: wrap-around keeps exactly the newest transitions; sampling sees only stored ones;
n-step returns follow each env's slots and stop at episode ends and at the newest step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apaa_jax.core import replay
from apaa_jax.core.types import Transition


def numbered(start, n, obs_size=2):
    values = jnp.arange(start, start + n, dtype=jnp.float32)
    return Transition(obs=jnp.repeat(values[:, None], obs_size, 1), action=values[:, None], reward=values,
                      next_obs=jnp.repeat(values[:, None] + 0.5, obs_size, 1), terminal=jnp.zeros(n),
                      truncated=jnp.zeros(n))


def test_after_wrap_around_it_holds_exactly_the_newest_capacity_transitions():
    buf = replay.init_buffer(5, 2, 1)
    add = jax.jit(replay.add)
    for i in range(4):
        buf = add(buf, numbered(2 * i, 2))  # 8 transitions, numbered 0..7, into 5 slots
    assert int(buf.size) == 5 and int(buf.insert_index) == 3
    assert sorted(np.asarray(buf.data.reward).tolist()) == [3.0, 4.0, 5.0, 6.0, 7.0]
    # the leaves stay aligned: every slot's obs, action and next_obs belong to its reward
    np.testing.assert_array_equal(buf.data.obs[:, 0], buf.data.reward)
    np.testing.assert_array_equal(buf.data.next_obs[:, 1], buf.data.reward + 0.5)
    np.testing.assert_array_equal(buf.data.action[:, 0], buf.data.reward)


def test_a_batch_that_straddles_the_end_wraps_to_the_front():
    buf = replay.init_buffer(4, 2, 1)
    buf = replay.add(buf, numbered(0, 3))
    buf = replay.add(buf, numbered(10, 3))
    np.testing.assert_array_equal(buf.data.reward, [11.0, 12.0, 2.0, 10.0])


def test_sampling_draws_only_stored_transitions():
    buf = replay.add(replay.init_buffer(100, 2, 1), numbered(1, 7))
    batch = replay.sample(buf, jax.random.PRNGKey(0), 1000)
    values = set(np.asarray(batch.reward).tolist())
    assert values == {1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0}  # all seen, nothing from empty slots


def test_too_large_a_batch_is_refused():
    with pytest.raises(ValueError, match="capacity"):
        replay.add(replay.init_buffer(2, 2, 1), numbered(0, 3))


def test_bytes_estimate_matches_the_allocation():
    buf = replay.init_buffer(10, 244, 17)
    actual = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(buf.data))
    assert replay.buffer_bytes(10, 244, 17) == actual == 10 * (244 * 2 + 17 + 3) * 4


# --------------------------------------------------------------------------- n-step returns

GAMMA = 0.5


def vector_step(t, rewards, terminal=(0, 0), truncated=(0, 0)):
    """Step t of two envs (the trainer's layout: env e of step t in slot 2t + e of the ring):
    obs = 10 t + e identifies the step, next_obs = obs + 0.5."""
    obs = jnp.asarray([10.0 * t, 10.0 * t + 1.0])
    return Transition(obs=obs[:, None], action=obs[:, None], reward=jnp.asarray(rewards, jnp.float32),
                      next_obs=obs[:, None] + 0.5, terminal=jnp.asarray(terminal, jnp.float32),
                      truncated=jnp.asarray(truncated, jnp.float32))


def n_step_by_start(buf, n_step=3, draws=4000):
    batch = jax.jit(replay.sample_n_step, static_argnums=(2, 3, 4, 5))(
        buf, jax.random.PRNGKey(1), draws, n_step, 2, GAMMA)
    out = {}
    for i in range(draws):
        out[float(batch.obs[i, 0])] = (float(batch.reward[i]), int(batch.horizon[i]), float(batch.next_obs[i, 0]),
                                       float(batch.terminal[i]), float(batch.truncated[i]))
    return out


def test_n_step_returns_stop_at_episode_ends_and_at_the_newest_step_by_hand():
    # env 0: rewards 1, 2, 4, 8, truncated at step 2; env 1: 10, 20, 40, 80, terminal at step 1
    buf = replay.init_buffer(8, 1, 1)
    for t, (r0, r1) in enumerate([(1, 10), (2, 20), (4, 40), (8, 80)]):
        buf = replay.add(buf, vector_step(t, (r0, r1), terminal=(0, t == 1), truncated=(t == 2, 0)))
    got = n_step_by_start(buf)
    assert got == {
        # start: (Σ γ^k r, m, next_obs of the m-th step, its terminal, its truncated)
        0.0: (1 + 0.5 * 2 + 0.25 * 4, 3, 20.5, 0.0, 1.0),  # three steps, the last one truncated
        10.0: (2 + 0.5 * 4, 2, 20.5, 0.0, 1.0),  # stops after the truncation
        20.0: (4.0, 1, 20.5, 0.0, 1.0),
        30.0: (8.0, 1, 30.5, 0.0, 0.0),  # the newest step: nothing after it yet
        1.0: (10 + 0.5 * 20, 2, 11.5, 1.0, 0.0),  # stops at the termination
        11.0: (20.0, 1, 11.5, 1.0, 0.0),
        21.0: (40 + 0.5 * 80, 2, 31.5, 0.0, 0.0),  # a new episode, up to the newest step
        31.0: (80.0, 1, 31.5, 0.0, 0.0),
    }


def test_n_step_returns_follow_each_env_across_the_wrap_around():
    buf = replay.init_buffer(8, 1, 1)
    for t, (r0, r1) in enumerate([(1, 10), (2, 20), (4, 40), (8, 80), (16, 160)]):  # step 4 overwrites step 0
        buf = replay.add(buf, vector_step(t, (r0, r1), truncated=(t == 2, 0)))
    got = n_step_by_start(buf)
    assert set(got) == {10.0, 11.0, 20.0, 21.0, 30.0, 31.0, 40.0, 41.0}  # step 0 is gone
    assert got[30.0] == (8 + 0.5 * 16, 2, 40.5, 0.0, 0.0)  # step 3's successor sits in slot 0
    assert got[11.0] == (20 + 0.5 * 40 + 0.25 * 80, 3, 31.5, 0.0, 0.0)
    assert got[21.0] == (40 + 0.5 * 80 + 0.25 * 160, 3, 41.5, 0.0, 0.0)
    assert got[20.0] == (4.0, 1, 20.5, 0.0, 1.0)
    assert got[40.0][:2] == (16.0, 1) and got[41.0][:2] == (160.0, 1)


def test_one_step_n_step_sampling_is_plain_sampling():
    buf = replay.init_buffer(8, 1, 1)
    for t in range(5):
        buf = replay.add(buf, vector_step(t, (t, -t), terminal=(t == 3, 0)))
    key = jax.random.PRNGKey(3)
    one = replay.sample_n_step(buf, key, 64, 1, 2, GAMMA)
    plain = replay.sample(buf, key, 64)
    np.testing.assert_array_equal(one.horizon, np.ones(64))
    for a, b in zip(jax.tree.leaves(one.replace(horizon=None)), jax.tree.leaves(plain)):
        np.testing.assert_array_equal(a, b)


def test_the_bootstrap_discount_is_gamma_to_the_horizon_unless_terminal():
    batch = vector_step(0, (0, 0), terminal=(0, 1))
    np.testing.assert_allclose(batch.bootstrap_discount(0.9), [0.9, 0.0])
    np.testing.assert_allclose(batch.replace(horizon=jnp.asarray([3.0, 2.0])).bootstrap_discount(0.9),
                               [0.9 ** 3, 0.0], rtol=1e-6)
