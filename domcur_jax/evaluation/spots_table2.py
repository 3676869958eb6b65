"""Table II on spots for one collector and seed: adapt on the collector's episode, predict
Uniform transitions of the same domain (``context_prediction``), and say where the error comes from.

Per collector: a ``ContextPredictor`` is trained on the collector's train-split episodes with
``train_targets`` Uniform transitions per episode (drawn for its xi) and scored on the held-out
episodes with ``test_targets`` fresh Uniform transitions each. The number reported is the squared
error of the predicted next state in the env's units summed over x, y and alpha, averaged over
targets and episodes, after observing ``after`` transitions of the collector's episode; the
record also has the curve over context lengths, the error per state dimension and per region
(``spots_reference.REGIONS``) and the model's validation curve.

Beside the model, the record has the same quantity for the Bayes-optimal predictor on the same
targets (``bayes_next_state``, keys ``floor_*``): the least error any model could reach with this
collector's context, so a model's gap to it and the collectors' spread under it can be read apart.

The targets' keys depend on the seed and the episode index only (``TARGET_KEYS``), so at one
seed every collector is tested on the same positions, actions and noise draws.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from domcur_jax.evaluation import bayes_next_state
from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation.spots_reference import errors_by_region, transition_regions, uniform_targets

TARGET_KEYS = {"train": 3000, "test": 3001}  # folded into PRNGKey(seed)
CURVE_LENGTHS = (0, 1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)


@dataclasses.dataclass(frozen=True)
class Table2Settings:
    train_targets: int = 32  # Uniform transitions per training episode
    test_targets: int = 64  # per held-out episode
    after: int = 50  # context transitions observed before the reported error


def curve_lengths(context_steps: int, after: int) -> list[int]:
    """The context lengths of the error curve: ``CURVE_LENGTHS`` up to T, T and ``after``."""
    return sorted({n for n in CURVE_LENGTHS if n <= context_steps} | {context_steps, after})


def target_key(seed: int, which: str) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(seed), TARGET_KEYS[which])


def test_targets(env: Any, held, seed: int, settings: Table2Settings = Table2Settings()):
    """The Uniform transitions the held-out episodes are scored on (the same for every collector at one seed)."""
    return uniform_targets(env, held.xi, target_key(seed, "test"), settings.test_targets)


def _summary(per_dim: np.ndarray, weights, lengths: list[int], after: int, regions: np.ndarray,
             prefix: str) -> dict[str, Any]:
    """The error after ``after`` transitions, its curve, per dimension and per region, from
    squared errors (N, M, K, obs)."""
    curve = cp.mean_error(per_dim, weights)
    at = per_dim[:, lengths.index(after)]  # (N, K, obs)
    return {f"{prefix}after": float(curve[lengths.index(after)]),
            f"{prefix}vs_n": [float(x) for x in curve],
            f"{prefix}by_dim": [float(x) for x in at.mean(axis=(0, 1))],
            f"{prefix}by_region": errors_by_region(at.sum(axis=-1), regions)}


def bayes_floor(env: Any, held, targets, settings: Table2Settings = Table2Settings(),
                use_target_state: bool = True, prefix: str = "floor_") -> dict[str, Any]:
    """The Bayes-optimal predictor's Table II record on ``held`` and ``targets`` (keys ``prefix*``);
    ``use_target_state=False``: the floor of a predictor blind to the target's own alpha."""
    lengths = curve_lengths(held.episode_length, settings.after)
    regions = transition_regions(env, targets.obs, targets.actions, targets.next_obs)
    per_dim = bayes_next_state.squared_errors(env, held, targets, lengths, use_target_state)
    return _summary(per_dim, held.weights, lengths, settings.after, regions, prefix)


def evaluate_collector(env: Any, train, held, config: cp.ContextPredictionConfig, seed: int,
                       settings: Table2Settings = Table2Settings()) -> dict[str, Any]:
    """Train and score one collector's context model; a JSON-ready record (see the module docstring)."""
    steps = held.episode_length
    if not 0 <= settings.after <= steps:
        raise ValueError(f"after={settings.after} needs 0 <= after <= T = {steps}")
    train_targets = uniform_targets(env, train.xi, target_key(seed, "train"), settings.train_targets)
    held_targets = test_targets(env, held, seed, settings)
    model = cp.train_context_predictor(train, train_targets, config)
    lengths = curve_lengths(steps, settings.after)
    per_dim = cp.squared_errors(model, held, held_targets, lengths)  # (N, M, K, obs)
    regions = transition_regions(env, held_targets.obs, held_targets.actions, held_targets.next_obs)
    v = model.validation
    return {
        **_summary(per_dim, held.weights, lengths, settings.after, regions, "error_"),
        "curve_lengths": lengths,
        **bayes_floor(env, held, held_targets, settings),
        "best_step": int(v.best_step),
        "updates_run": int(v.updates_run),
        "validation_steps": [int(x) for x in np.asarray(v.steps)],
        "validation_losses": [float(x) for x in np.asarray(v.losses)],
    }
