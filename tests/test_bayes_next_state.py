"""The Bayes-optimal next-state predictor of spots on hand-computed cases."""
from __future__ import annotations

import math

import numpy as np
import pytest

import envs
from domcur_jax.evaluation import bayes_next_state as bns
from domcur_jax.evaluation.context_prediction import ReferenceTargets
from domcur_jax.evaluation.dataset import IndependentTransitions, TransitionDataset

ENV = envs.make("spots")  # spot 0 has its centre at (0, 6) and radius 2

# One chained context episode: the reset at the origin, spot 0's centre with alpha 3 (its
# loading is 1 there, so xi_0 is about 3), then a point outside every region.
CONTEXT = np.array([[[0.0, 0.0, 0.0], [0.0, 6.0, 3.0], [0.0, 3.0, 0.0]]], np.float32)
# Three targets: from outside into spot 0 at distance 1.25 (loading 0.375, the action clipped
# to 25); from spot 0's centre with alpha -2 to distance 1 (loading 0.5); into the wall.
TARGET_S = np.array([[[0.0, 3.5, 0.0], [0.0, 6.0, -2.0], [-9.0, -9.0, 0.0]]], np.float32)
TARGET_A = np.array([[[0.0, 30.0], [0.0, -20.0], [-25.0, 0.0]]], np.float32)
POSITIONS = np.array([[0.0, 4.75], [0.0, 5.0], [-10.0, -9.0]])


def _targets(next_obs=None) -> ReferenceTargets:
    next_obs = np.zeros_like(TARGET_S) if next_obs is None else next_obs
    return ReferenceTargets(TARGET_S, TARGET_A, np.asarray(next_obs, np.float32))


def test_the_regions_of_the_hand_placed_points():
    assert [int(ENV.region(np.asarray(p, np.float32))) for p in ([0, 6], [0, 3], [0, 3.5], [0, 4.75], [0, 5])] \
        == [0, -1, -1, 0, 0]


def test_the_prediction_combines_the_context_seen_so_far_with_the_targets_own_alpha():
    pred = bns.predicted_next_states(ENV, CONTEXT, [0, 1, 2], _targets())  # (1, 3, 3, 3)
    assert pred.shape == (1, 3, 3, 3)
    np.testing.assert_allclose(pred[0, :, :, :2], np.broadcast_to(POSITIONS, (3, 3, 2)), atol=1e-6)
    alpha = pred[0, :, :, 2]
    # obs[0] alone (the origin) says nothing of xi_0: the prior's mean 0, or the target's own -2
    np.testing.assert_allclose(alpha[0], [0.0, 0.5 * -2.0, 0.0], atol=1e-4)
    # obs[0..1] add alpha 3 at the centre: xi_0 = 3, or (3 - 2) / 2 with the target's equally precise alpha
    np.testing.assert_allclose(alpha[1], [0.375 * 3.0, 0.5 * 0.5, 0.0], atol=1e-4)
    np.testing.assert_allclose(alpha[2], alpha[1], atol=1e-6)  # obs[2] informs nothing


def test_without_the_target_state_only_the_context_informs():
    alpha = bns.predicted_next_states(ENV, CONTEXT, [0, 1], _targets(), use_target_state=False)[0, :, :, 2]
    np.testing.assert_allclose(alpha, [[0.0, 0.0, 0.0], [0.375 * 3.0, 0.5 * 3.0, 0.0]], atol=1e-4)


def test_the_posterior_mean_is_truncated_to_the_prior_box():
    # alpha 8 at the centre: N(8, 1e-4) cut at xi_high = 8 has the half-normal mean 8 - 0.01 sqrt(2/pi)
    context = CONTEXT.copy()
    context[0, 1, 2] = 8.0
    alpha = bns.predicted_next_states(ENV, context, [1], _targets(), use_target_state=False)[0, 0, 0, 2]
    assert alpha == pytest.approx(0.375 * (8.0 - 0.01 * math.sqrt(2.0 / math.pi)), abs=2e-5)


def test_squared_errors_per_dimension_and_the_independent_layout():
    truth = np.concatenate([POSITIONS[None], np.array([[[1.0], [0.0], [0.5]]])], axis=-1)
    chained = TransitionDataset(obs=CONTEXT, actions=np.zeros((1, 2, 2), np.float32), xi=np.zeros((1, 3), np.float32))
    err = bns.squared_errors(ENV, chained, _targets(truth), [1])
    np.testing.assert_allclose(err[0, 0], [[0, 0, (1.0 - 1.125) ** 2], [0, 0, 0.25 ** 2], [0, 0, 0.25]], atol=1e-4)
    # independent transitions: n of them are the observations s_0, s'_0, ..., s'_{n-1}
    independent = IndependentTransitions(obs=CONTEXT[:, [0, 2]], actions=np.zeros((1, 2, 2), np.float32),
                                         next_obs=CONTEXT[:, [1, 0]], xi=np.zeros((1, 3), np.float32))
    obs, counts = bns.context_observations(independent, [0, 1, 2])
    assert counts == [-1, 1, 3]
    np.testing.assert_array_equal(obs[0, :2], CONTEXT[0, [0, 1]])
    alpha = bns.predicted_next_states(ENV, obs, counts, _targets(), use_target_state=False)[0, :, 0, 2]
    np.testing.assert_allclose(alpha, [0.0, 1.125, 1.125], atol=1e-4)


def test_bad_shapes_and_counts_are_refused():
    with pytest.raises(ValueError, match="context_obs must have shape"):
        bns.predicted_next_states(ENV, CONTEXT[0], [0], _targets())
    with pytest.raises(ValueError, match="counts must lie in -1..2"):
        bns.predicted_next_states(ENV, CONTEXT, [3], _targets())
