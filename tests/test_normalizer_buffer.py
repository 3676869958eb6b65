"""Running statistics and the episode-pair ring buffer."""
import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax.buffer import EpisodeBuffer, fit_capacity
from domcur_jax.normalizer import RunningStats


def test_running_stats_match_batch_statistics():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)) for n in (5, 17, 40)]
    stats = RunningStats.create(4)
    for b in batches:
        stats = stats.merge(jnp.asarray(b))
    everything = np.concatenate(batches)
    np.testing.assert_allclose(stats.mean, everything.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.var, everything.var(0), rtol=1e-4)
    assert float(stats.count) == len(everything)


def test_running_stats_weights_drop_samples():
    x = jnp.array([[1.0], [2.0], [jnp.nan], [100.0]])
    stats = RunningStats.create(1).merge(x, jnp.array([1.0, 1.0, 0.0, 0.0]))
    np.testing.assert_allclose(stats.mean, [1.5])
    np.testing.assert_allclose(stats.var, [0.25])
    empty = stats.merge(x, jnp.zeros(4))
    np.testing.assert_allclose(empty.mean, stats.mean)


def test_buffer_ring_and_valid_sampling():
    buf = EpisodeBuffer.create(pairs=3, episode_length=2, obs_size=1, action_size=1)
    obs, actions, weights = buf.sample(jax.random.PRNGKey(0), 4)
    assert float(weights.sum()) == 0.0  # nothing valid yet
    for value in (1.0, 2.0):
        o = jnp.full((2, 2, 3, 1), value)
        buf = buf.push(o, o[:, :, :2], jnp.array([True, value == 1.0]))
    # 4 pairs into 3 slots: (1, valid) -> 0, (1, valid) -> 1, (2, valid) -> 2, (2, invalid) -> 0.
    np.testing.assert_array_equal(np.asarray(buf.valid), [False, True, True])
    assert int(buf.cursor) == 1
    obs, actions, weights = buf.sample(jax.random.PRNGKey(1), 200)
    assert float(weights.min()) == 1.0
    np.testing.assert_array_equal(np.unique(np.asarray(obs)), [1.0, 2.0])  # never slot 0


def test_fit_capacity_sizes_down_loudly():
    assert fit_capacity(100, 10, 10_000) == (100, None)
    capacity, message = fit_capacity(25_000, 1000, 4_000_000)
    assert capacity == 1000
    assert "sized down from 25000 to 1000" in message
    assert fit_capacity(5, 10, None) == (5, None)
