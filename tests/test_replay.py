"""The ring buffer: wrap-around keeps exactly the newest transitions; sampling sees only stored ones."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apaa_jax import replay
from apaa_jax.types import Transition


def numbered(start, n, obs_size=2):
    values = jnp.arange(start, start + n, dtype=jnp.float32)
    return Transition(obs=jnp.repeat(values[:, None], obs_size, 1), action=values[:, None], reward=values,
                      next_obs=jnp.repeat(values[:, None] + 0.5, obs_size, 1), terminal=jnp.zeros(n))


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


def test_a_write_under_a_false_where_leaves_the_buffer_as_it_was():
    add = jax.jit(replay.add)
    buf = add(replay.init_buffer(4, 2, 1), numbered(0, 3))
    skipped = add(buf, numbered(10, 3), jnp.asarray(False))
    for a, b in zip(jax.tree.leaves(buf), jax.tree.leaves(skipped)):
        np.testing.assert_array_equal(a, b)
    written = add(buf, numbered(10, 3), jnp.asarray(True))
    for a, b in zip(jax.tree.leaves(replay.add(buf, numbered(10, 3))), jax.tree.leaves(written)):
        np.testing.assert_array_equal(a, b)
    assert int(written.size) == 4 and int(written.insert_index) == 2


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
    assert replay.buffer_bytes(10, 244, 17) == actual == 10 * (244 * 2 + 17 + 2) * 4
