"""domcur_jax.evaluation.sequence_models: xi identification and the LSTM next-state model.

Synthetic identifiable dynamics: s' = s + dt * xi * a + noise, xi ~ U(-1, 1)^2, actions of
random sign and magnitude in [0.5, 1.5]. With noise comparable to the signal one transition
says little about xi and the history says a lot, so errors must fall with t.
"""
import dataclasses

import jax
import numpy as np
import pytest

from domcur_jax.evaluation import fitting
from domcur_jax.evaluation import sequence_models as sm
from domcur_jax.evaluation.dataset import TransitionDataset, split

T = 20


def synthetic(n, t=T, noise=0.05, dt=0.1, seed=0):
    rng = np.random.default_rng(seed)
    xi = rng.uniform(-1, 1, (n, 2))
    a = rng.uniform(0.5, 1.5, (n, t, 2)) * rng.choice([-1.0, 1.0], (n, t, 2))
    obs = np.zeros((n, t + 1, 2))
    obs[:, 0] = rng.normal(size=(n, 2))
    for k in range(t):
        obs[:, k + 1] = obs[:, k] + dt * xi * a[:, k] + noise * rng.normal(size=(n, 2))
    return TransitionDataset(obs.astype(np.float32), a.astype(np.float32), xi.astype(np.float32))


@pytest.fixture(scope="module")
def data():
    return split(synthetic(512), 0.75, jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def identifier(data):
    config = sm.IdentifierConfig(pre_hidden=(32, 32, 32), post_hidden=(32, 32), steps=400, learning_rate=3e-3)
    return sm.train_identifier(data[0], config)


@pytest.fixture(scope="module")
def next_state(data):
    config = sm.NextStateConfig(pre_hidden=(32,), lstm_size=16, post_hidden=(32, 32), steps=400, learning_rate=3e-3)
    return sm.train_next_state(data[0], config)


def test_identifier_beats_guessing_the_mean_and_improves_with_samples(data, identifier):
    train, held_out = data
    curve = sm.identification_error(identifier, held_out)
    baseline = sm.mean_prediction_error(train, held_out)
    assert curve.shape == (T,) and np.isfinite(curve).all()
    assert sm.error_after(curve, 10) < 0.5 * baseline, (curve, baseline)
    assert curve[-1] < 0.6 * curve[0] and curve[4] < curve[0] and curve[-1] < curve[4], curve
    assert np.isfinite(identifier.losses).all() and identifier.losses[-20:].mean() < identifier.losses[:20].mean()


def test_identifier_estimate_at_t_uses_transitions_up_to_t_only(data, identifier):
    ds = data[1].take(np.arange(8))
    k = 6
    obs = np.array(ds.obs)
    obs[:, k + 1] += 3.0  # s'_k: changes transition k (and k+1)
    before, after = sm.predict_xi(identifier, ds), sm.predict_xi(identifier, ds.replace(obs=obs))
    np.testing.assert_array_equal(before[:, :k], after[:, :k])
    assert np.abs(before[:, k] - after[:, k]).max() > 1e-4


def test_identification_error_is_the_weighted_episode_mean(data, identifier):
    ds = data[1].take(np.arange(6))
    w = np.array([0.0, 1.0, 2.0, 0.5, 0.0, 3.0], np.float32)
    dist = np.linalg.norm(sm.predict_xi(identifier, ds) - np.asarray(ds.xi)[:, None], axis=-1)
    np.testing.assert_allclose(sm.identification_error(identifier, ds.replace(weights=w)),
                               np.average(dist, axis=0, weights=w), rtol=1e-5)
    np.testing.assert_allclose(sm.identification_error(identifier, ds), dist.mean(0), rtol=1e-5)


def test_error_after_counts_samples():
    curve = np.arange(10.0, 0.0, -1.0)
    assert sm.error_after(curve, 1) == 10.0 and sm.error_after(curve, 10) == 1.0
    for n in (0, 11):
        with pytest.raises(ValueError, match="1 <= n <= T = 10"):
            sm.error_after(curve, n)
    assert sm.prediction_error_after(curve, 0) == 10.0 and sm.prediction_error_after(curve, 9) == 1.0
    with pytest.raises(ValueError, match="0 <= n <= T - 1 = 9"):
        sm.prediction_error_after(curve, 10)


def test_next_state_prediction_never_sees_the_transition_it_predicts(data, next_state):
    ds = data[1].take(np.arange(8))
    k = 6
    obs = np.array(ds.obs)
    obs[:, k + 1] += 3.0  # s'_k: the target of step k, the start of step k+1
    before = sm.predict_next_state(next_state, ds)
    after = sm.predict_next_state(next_state, ds.replace(obs=obs))
    np.testing.assert_array_equal(before[:, : k + 1], after[:, : k + 1])
    assert np.abs(before[:, k + 1] - after[:, k + 1]).max() > 1e-4
    # the error curve moves only from step k on (k: its target changed)
    c_before = sm.next_state_error(next_state, ds)
    c_after = sm.next_state_error(next_state, ds.replace(obs=obs))
    np.testing.assert_array_equal(c_before[:k], c_after[:k])


def test_next_state_model_learns_from_history(data, next_state):
    train, held_out = data
    curve = sm.next_state_error(next_state, held_out)
    assert curve.shape == (T,) and np.isfinite(curve).all()
    # t = 0: no history, the best guess is no mean change (error ~ 1 in normalised units)
    assert curve[0] > 0.8, curve
    assert curve[5:].mean() < 0.7 * curve[0], curve
    same = sm.next_state_error(next_state, held_out, delta_stats=sm.delta_statistics(train))
    np.testing.assert_allclose(same, curve, rtol=1e-3, atol=1e-6)


def test_configs_refuse_nonsense():
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        sm.IdentifierConfig(steps=0)
    with pytest.raises(ValueError, match="weight_decay must be >= 0"):
        sm.NextStateConfig(weight_decay=-1.0)
    with pytest.raises(ValueError, match="pre_hidden"):
        sm.IdentifierConfig(pre_hidden=(16, 0))


def _overfit_case(kind):
    """(data, config, train, held-out error) where training long on few episodes fits noise."""
    if kind == "identifier":
        # xi shuffled across episodes: the transitions say nothing about it, all there is to learn is noise
        data = synthetic(96, t=10, seed=3)
        data = data.replace(xi=np.random.default_rng(4).permutation(np.asarray(data.xi)))
        config = sm.IdentifierConfig(pre_hidden=(32, 32, 32), post_hidden=(32, 32), steps=600, learning_rate=1e-2,
                                     eval_every=25, validation_fraction=0.25)
        return data, config, sm.train_identifier, lambda m, ds: float(np.mean(sm.identification_error(m, ds)))
    # next state: transition noise 6x the signal, so the history says little and the net memorises noise
    data = synthetic(48, t=10, noise=0.6, seed=3)
    config = sm.NextStateConfig(pre_hidden=(64,), lstm_size=32, post_hidden=(64, 64), steps=600, learning_rate=1e-2,
                                eval_every=25, validation_fraction=0.25)
    return data, config, sm.train_next_state, lambda m, ds: float(np.mean(sm.next_state_error(m, ds)))


@pytest.mark.parametrize("kind", ["identifier", "next_state"])
def test_early_stopping_keeps_a_better_update_than_the_last(kind):
    data, config, train_fn, held_out_error = _overfit_case(kind)
    train, held = split(data, 0.5, jax.random.PRNGKey(1))
    best = train_fn(train, config)
    last = train_fn(train, dataclasses.replace(config, keep_best=False))
    # One run twice (same holdout, same updates): only the returned parameters differ.
    np.testing.assert_array_equal(best.losses, last.losses)
    np.testing.assert_array_equal(best.validation.losses, last.validation.losses)
    v = best.validation
    assert list(np.asarray(v.steps)) == list(range(0, config.steps + 1, config.eval_every))
    assert v.best_step == int(np.asarray(v.steps)[np.argmin(np.asarray(v.losses))]) < config.steps
    assert last.validation.best_step == config.steps
    best_error, last_error = held_out_error(best, held), held_out_error(last, held)
    assert best_error < 0.95 * last_error, (best_error, last_error)
    if kind == "identifier":  # overfitted, the last update is worse than no data; the kept one is not
        guess = sm.mean_prediction_error(train, held)
        assert last_error > 1.1 * guess and best_error < 1.05 * guess, (best_error, last_error, guess)


def test_without_validation_the_last_update_is_kept():
    config = sm.IdentifierConfig(pre_hidden=(8,), post_hidden=(8,), steps=3, validation_fraction=0.0)
    trained = sm.train_identifier(synthetic(8, t=4), config)
    assert trained.validation.best_step == 3 and trained.validation.steps.size == 0


def test_validation_fraction_is_checked():
    with pytest.raises(ValueError, match=r"validation_fraction must be in \[0, 1\)"):
        sm.IdentifierConfig(validation_fraction=1.0)
    with pytest.raises(ValueError, match="eval_every must be a positive integer"):
        sm.NextStateConfig(eval_every=0)


@pytest.mark.parametrize("train, config_type", [(sm.train_identifier, sm.IdentifierConfig),
                                                (sm.train_next_state, sm.NextStateConfig)])
def test_fits_of_equal_models_on_same_shaped_data_share_one_compiled_update(train, config_type):
    """One model per collector and seed: the second fit reuses the first's traced update, and a
    fit on other data of the same shapes gets that data's own result."""
    config = config_type(pre_hidden=(8,), lstm_size=4, post_hidden=(8,), steps=3, eval_every=1, seed=5)
    first = train(synthetic(12, t=6, seed=1), config)
    updates, validations = fitting._update._cache_size(), fitting._validation_loss._cache_size()
    again = train(synthetic(12, t=6, seed=2), config)
    assert fitting._update._cache_size() == updates and fitting._validation_loss._cache_size() == validations
    assert not np.allclose(first.losses, again.losses)
