"""Table II on spots: the context model's quantity on hand-computed cases, which context it
reads, the Uniform targets and the regions.

The quantity: the squared error of the predicted next state in the env's units, summed over
the state dimensions (x, y, alpha), averaged over the targets and the episodes, after the
model has read n transitions of the collector's episode.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation import spots_reference as ref
from domcur_jax.evaluation import spots_table2
from domcur_jax.evaluation.dataset import TransitionDataset
from domcur_jax.evaluation.fitting import Validation
from domcur_jax.normalizer import RunningStats


def _stats(mean, std):
    mean = jnp.asarray(mean, jnp.float32)
    return RunningStats(mean=mean, var=jnp.asarray(std, jnp.float32) ** 2 * jnp.ones_like(mean), count=jnp.ones(()))


def _context(n=2, t=4, seed=0):
    rng = np.random.default_rng(seed)
    return TransitionDataset(rng.normal(size=(n, t + 1, 3)).astype(np.float32),
                             rng.normal(size=(n, t, 2)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32))


def _model(change_mean, seed=0):
    """A trained-model record whose network answers 0 (normalised) for every input: it predicts
    the change ``change_mean`` for every target, whatever the context."""
    config = cp.ContextPredictionConfig(pre_hidden=(4,), lstm_size=3, post_hidden=(5,))
    net = cp.ContextPredictor(3, config.pre_hidden, config.lstm_size, config.post_hidden)
    params = net.init(jax.random.PRNGKey(seed), jnp.zeros((1, 4, 8)), jnp.zeros((1, 1), jnp.int32),
                      jnp.zeros((1, 2, 5)))
    mlp = params["params"]["MLP_0"]
    last = sorted(mlp)[-1]
    mlp[last] = jax.tree.map(jnp.zeros_like, mlp[last])
    v = Validation(jnp.zeros(0, jnp.int32), jnp.zeros(0), 0, 0)
    return cp.TrainedContextPredictor(params, _stats(np.zeros(8), 1.0), _stats(np.zeros(3), 1.0),
                                      _stats(np.zeros(2), 1.0), _stats(change_mean, 2.0), jnp.zeros(0), v, config, 3)


def test_the_table2_quantity_on_a_hand_computed_case():
    # predicted s' = s + (0.5, 0, 1) for every target
    model = _model([0.5, 0.0, 1.0])
    s = np.array([[[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]],
                  [[0.0, 0.0, 0.0], [3.0, 3.0, 3.0]]], np.float32)  # (N=2, K=2, 3)
    s_next = np.array([[[1.5, 2.0, 3.0], [0.0, -1.0, 0.0]],
                       [[0.5, 0.0, 1.0], [3.5, 3.0, 2.0]]], np.float32)
    targets = cp.ReferenceTargets(s, np.zeros((2, 2, 2), np.float32), s_next)
    # squared errors per dim: ep 0: (0, 0, 4), (0.25, 1, 1); ep 1: (0, 0, 0), (0, 0, 4)
    # summed over dims: ep 0: 4, 2.25 -> mean 3.125; ep 1: 0, 4 -> mean 2
    context = _context()
    per_dim = cp.squared_errors(model, context, targets, [0, 3])
    assert per_dim.shape == (2, 2, 2, 3)
    np.testing.assert_allclose(per_dim[0, 1], [[0, 0, 4], [0.25, 1, 1]], atol=1e-6)
    np.testing.assert_allclose(cp.error_curve(model, context, targets, [0, 3]), [2.5625, 2.5625], rtol=1e-6)
    weighted = context.replace(weights=np.array([3.0, 1.0], np.float32))  # (3 * 3.125 + 2) / 4
    np.testing.assert_allclose(cp.error_curve(model, weighted, targets, [2]), [2.84375], rtol=1e-6)
    # alpha alone: ep 0 (4 + 1) / 2, ep 1 (0 + 4) / 2 -> 2.25; x and y: ep 0 1.25 / 2, ep 1 0 -> 0.3125
    np.testing.assert_allclose(cp.error_curve(model, context, targets, [1], dims=[2]), [2.25], rtol=1e-6)
    np.testing.assert_allclose(cp.error_curve(model, context, targets, [1], dims=[0, 1]), [0.3125], rtol=1e-6)


def test_the_prediction_after_n_reads_exactly_the_first_n_context_transitions():
    config = cp.ContextPredictionConfig(pre_hidden=(8,), lstm_size=4, post_hidden=(8,))
    net = cp.ContextPredictor(3, config.pre_hidden, config.lstm_size, config.post_hidden)
    context = _context(n=3, t=6, seed=1)
    model = dataclasses.replace(_model(np.zeros(3)), config=config)
    params = net.init(jax.random.PRNGKey(2), jnp.zeros((1, 6, 8)), jnp.zeros((1, 1), jnp.int32), jnp.zeros((1, 2, 5)))
    model = model.replace(params=params)
    rng = np.random.default_rng(5)
    targets = cp.ReferenceTargets(*(rng.normal(size=(3, 4, d)).astype(np.float32) for d in (3, 2, 3)))
    k = 3  # change transition k of the context (its s', i.e. obs[k + 1])
    obs = np.array(context.obs)
    obs[:, k + 1] += 2.0
    lengths = list(range(7))
    before = cp.predict_next_states(model, context, targets, lengths)
    after = cp.predict_next_states(model, context.replace(obs=obs), targets, lengths)
    np.testing.assert_array_equal(before[:, : k + 1], after[:, : k + 1])  # n <= k: not read yet
    assert np.abs(before[:, k + 1] - after[:, k + 1]).min() > 0  # n = k + 1: read
    with pytest.raises(ValueError, match="context lengths must lie in 0..T = 6"):
        cp.predict_next_states(model, context, targets, [7])


def test_uniform_targets_are_drawn_in_each_episodes_domain_with_common_draws():
    env = envs.make("spots")
    xi = np.array([[4.0, -6.0, 2.0], [-3.0, 7.0, 1.0]], np.float32)
    t = ref.uniform_targets(env, xi, jax.random.PRNGKey(0), 4000)
    assert t.obs.shape == (2, 4000, 3) and t.actions.shape == (2, 4000, 2)
    centres, rho = np.asarray(env.spot_centres), env.spot_radius
    for episode in range(2):
        pos, alpha = t.next_obs[episode, :, :2], t.next_obs[episode, :, 2]
        d = np.linalg.norm(pos[:, None] - centres[None], axis=-1)  # (K, 3)
        for i in range(3):
            inside = d[:, i] < rho
            assert inside.sum() > 20
            np.testing.assert_allclose(alpha[inside], (1 - d[inside, i] / rho) * xi[episode, i], atol=0.05)
    other = ref.uniform_targets(env, xi[::-1], jax.random.PRNGKey(0), 4000)  # same keys, other xi
    np.testing.assert_array_equal(other.obs[:, :, :2], t.obs[:, :, :2])
    np.testing.assert_array_equal(other.actions, t.actions)


def test_regions_of_hand_placed_transitions():
    env = envs.make("spots")
    spot0, honey = np.asarray(env.spot_centres)[0], np.asarray(env.honeypot_centre)
    s = np.array([[*spot0, 0.0], [*honey, 0.0], [9.9, 0.0, 0.0], [-3.0, -6.0, 0.0], [0.0, -9.5, 0.0]])
    a = np.array([[0.0, 0.0], [0.0, 0.0], [10.0, 0.0], [0.0, 0.0], [0.0, -5.0]])
    s_next = s.copy()
    s_next[:, :2] = np.clip(s[:, :2] + env.dt * a, -10, 10)
    assert list(ref.transition_regions(env, s, a, s_next)) == [0, 3, ref.WALL, ref.ELSEWHERE, ref.ELSEWHERE]
    table = ref.errors_by_region(np.array([1.0, 2.0, 3.0, 4.0, 6.0]), np.array([0, 3, 4, 5, 5]))
    assert table["elsewhere"] == {"share": 0.4, "mean": 5.0, "contribution": 2.0}
    assert table["spot 1"]["share"] == 0 and table["spot 1"]["contribution"] == 0
    assert sum(r["contribution"] for r in table.values()) == pytest.approx(16.0 / 5)


def test_curve_lengths_and_config_checks():
    assert spots_table2.curve_lengths(100, 50) == [0, 1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100]
    assert spots_table2.curve_lengths(30, 29) == [0, 1, 2, 5, 10, 20, 29, 30]
    with pytest.raises(ValueError, match="lengths_per_episode must be a positive integer"):
        cp.ContextPredictionConfig(lengths_per_episode=0)
