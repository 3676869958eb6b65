"""Early stopping of the evaluation's sequence models: the patience rule on hand-made loss
sequences, and the training loop (``fitting.fit``) stopping on a plateau and keeping the best update.

The loop is tested on a one-parameter model: p is fitted to training episodes whose value is 1
while the validation episodes' value is 0.5, so the validation loss (p - 0.5)^2 falls while p
climbs from 0 to 0.5 and then rises -- a known best update in the middle of the run.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from domcur_jax.evaluation import fitting
from domcur_jax.evaluation import sequence_models as sm
from domcur_jax.evaluation.dataset import TransitionDataset
from domcur_jax.evaluation.early_stopping import Patience, PlateauTracker, stop_check

LOSSES = [5.0, 4.0, 3.0, 3.1, 3.05, 2.99, 3.2, 3.3]


def test_patience_stops_after_that_many_checks_without_improvement():
    # 3.1 and 3.05 do not beat 3.0: the second of them makes 2 in a row
    assert stop_check(LOSSES, Patience(2)) == (4, 2)
    # 2.99 beats 3.0 and resets the count; 3.2, 3.3 are only 2 of 3: the rule never fires
    assert stop_check(LOSSES, Patience(3)) == (7, 5)
    # a 1 % margin: 2.99 is no improvement on 3.0 (3.1, 3.05, 2.99 are 3 in a row), but the
    # lowest loss is still the one kept
    assert stop_check(LOSSES, Patience(3, min_rel_improvement=0.01)) == (5, 5)
    assert stop_check(LOSSES, None) == (7, 5)


def test_a_steadily_improving_curve_never_stops_and_nan_is_never_kept():
    assert stop_check([1.0 / k for k in range(1, 30)], Patience(1)) == (28, 28)
    tracker = PlateauTracker(Patience(2))
    assert [tracker.update(x) for x in (float("nan"), 2.0, float("nan"), float("nan"))] == [False, False, False, True]
    assert tracker.best_index == 1 and tracker.best_loss == 2.0


def test_patience_is_checked():
    with pytest.raises(ValueError, match="patience must be a positive integer"):
        Patience(0)
    with pytest.raises(ValueError, match="min_rel_improvement must be in"):
        Patience(2, min_rel_improvement=1.0)
    with pytest.raises(ValueError, match="patience must be a positive integer"):
        sm.IdentifierConfig(patience=0)


# --- the training loop on a plateau ------------------------------------------------------------


def _scalar_case(n=40):
    config = sm.IdentifierConfig(steps=2000, batch_size=8, learning_rate=0.01, eval_every=5, patience=4,
                                 validation_fraction=0.25, seed=0)
    fit_idx, val_idx = fitting.holdout(n, config)
    values = np.ones(n, np.float32)
    values[val_idx] = 0.5

    def loss_fn(params, batch, w, key):
        (x,) = batch
        return jnp.sum(w * (params["p"] - x) ** 2) / jnp.sum(w)

    data = (jnp.asarray(values),)
    return loss_fn, data, jnp.ones(n, jnp.float32), config


def _run(config):
    loss_fn, data, weights, _ = _scalar_case()
    return fitting.fit(loss_fn, {"p": jnp.zeros(())}, data, weights, config, jax.random.PRNGKey(1))


def test_fit_stops_on_a_plateau_long_before_the_budget():
    config = _scalar_case()[3]
    params, losses, v = _run(config)
    steps, val = np.asarray(v.steps), np.asarray(v.losses)
    assert v.updates_run == steps[-1] == losses.size < config.steps // 4
    # it stopped exactly where the rule fires on its own validation curve
    assert stop_check(val, Patience(config.patience)) == (val.size - 1, int(np.argmin(val)))
    assert val.size - 1 - int(np.argmin(val)) == config.patience
    # without patience the same run goes on to the budget
    _, losses_all, v_all = _run(dataclasses.replace(config, patience=None))
    assert v_all.updates_run == losses_all.size == config.steps
    np.testing.assert_array_equal(losses_all[: losses.size], losses)


def test_fit_returns_the_parameters_of_the_best_check_not_the_last():
    config = _scalar_case()[3]
    params, _, v = _run(config)
    val = np.asarray(v.losses)
    assert v.best_step == int(np.asarray(v.steps)[np.argmin(val)]) < v.updates_run
    # the parameters after exactly best_step updates of the same run (same keys, same order)
    replay, _, _ = _run(dataclasses.replace(config, steps=v.best_step, patience=None, keep_best=False))
    assert float(params["p"]) == float(replay["p"])
    assert abs(float(params["p"]) - 0.5) < 0.05  # the validation optimum
    last, _, v_last = _run(dataclasses.replace(config, keep_best=False))
    assert v_last.best_step == v_last.updates_run == v.updates_run and float(last["p"]) > float(params["p"]) + 0.05


def test_the_identifier_stops_early_on_data_without_information():
    # xi independent of the transitions: nothing to learn, the validation loss stops improving soon
    rng = np.random.default_rng(3)
    obs = np.cumsum(rng.normal(size=(96, 11, 2)), axis=1).astype(np.float32)
    data = TransitionDataset(obs, rng.normal(size=(96, 10, 2)).astype(np.float32),
                             rng.uniform(-1, 1, (96, 2)).astype(np.float32))
    config = sm.IdentifierConfig(pre_hidden=(16,), post_hidden=(16,), steps=3000, learning_rate=1e-2,
                                 eval_every=20, patience=3, validation_fraction=0.25)
    trained = sm.train_identifier(data, config)
    v = trained.validation
    assert v.updates_run < 1000 and trained.losses.size == v.updates_run
    assert v.best_step == int(np.asarray(v.steps)[np.argmin(np.asarray(v.losses))])


def test_a_plateau_with_a_decay_left_goes_on_from_the_best_with_a_smaller_step():
    config = _scalar_case()[3]
    _, _, plain = _run(config)
    params, losses, v = _run(dataclasses.replace(config, lr_decays=1, lr_decay_factor=0.1))
    assert v.decayed_at == (plain.updates_run,) and plain.decayed_at == ()
    assert plain.updates_run < v.updates_run == losses.size < config.steps
    assert float(np.min(v.losses)) <= float(np.min(plain.losses))
    # training went on from the best check's p (not from the overshoot at the stop), with
    # small steps: the next check is back near the best loss, far below the stopping one
    steps, val = np.asarray(v.steps), np.asarray(v.losses)
    stop = int(np.flatnonzero(steps == plain.updates_run)[0])
    assert val[stop + 1] < 0.5 * val[stop] and val[stop + 1] < 2 * float(np.min(plain.losses)) + 1e-4
