"""Table II on spots (``table2``'s protocol): the reference is Uniform -- independent transitions
drawn in the episode's domain (``spots_reference.uniform_targets``) -- and the record says where
the error comes from.

Beside ``table2.evaluate_collector``'s record, spots adds the error per region of the target
transition (``spots_reference.REGIONS``) and the same quantity for the Bayes-optimal predictor
on the same targets (``bayes_next_state``, keys ``floor_*``): the least error any model could
reach with this collector's context, so a model's gap to it and the collectors' spread under it
can be read apart.

The Uniform targets' keys depend on the seed and the episode index only (``table2.TARGET_KEYS``),
so at one seed every collector is tested on the same positions, actions and noise draws.
"""
from __future__ import annotations

import functools
from typing import Any

import numpy as np

from domcur_jax.evaluation import bayes_next_state
from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation import table2
from domcur_jax.evaluation.spots_reference import errors_by_region, transition_regions, uniform_targets
from domcur_jax.evaluation.table2 import CURVE_LENGTHS, TARGET_KEYS, Table2Settings, curve_lengths, target_key  # noqa: F401


def uniform_reference(env: Any) -> table2.Reference:
    """spots' ``Reference``: Uniform transitions in the given domains."""
    return lambda xi, key, count: uniform_targets(env, xi, key, count)


def test_targets(env: Any, held, seed: int, settings: Table2Settings = Table2Settings()):
    """The Uniform transitions the held-out episodes are scored on (the same for every collector at one seed)."""
    return uniform_targets(env, held.xi, target_key(seed, "test"), settings.test_targets)


def _by_region(env: Any, targets: cp.ReferenceTargets, per_dim: np.ndarray, lengths: list[int], after: int,
               prefix: str) -> dict[str, Any]:
    regions = transition_regions(env, targets.obs, targets.actions, targets.next_obs)
    return {f"{prefix}by_region": errors_by_region(per_dim[:, lengths.index(after)].sum(axis=-1), regions)}


def bayes_floor(env: Any, held, targets, settings: Table2Settings = Table2Settings(),
                use_target_state: bool = True, prefix: str = "floor_") -> dict[str, Any]:
    """The Bayes-optimal predictor's Table II record on ``held`` and ``targets`` (keys ``prefix*``);
    ``use_target_state=False``: the floor of a predictor blind to the target's own alpha."""
    lengths = curve_lengths(held.episode_length, settings.after)
    per_dim = bayes_next_state.squared_errors(env, held, targets, lengths, use_target_state)
    return {**table2.summary(per_dim, held.weights, lengths, settings.after, prefix, None),
            **_by_region(env, targets, per_dim, lengths, settings.after, prefix)}


def _breakdown(env: Any, settings: Table2Settings, held, targets, per_dim, lengths) -> dict[str, Any]:
    return {**_by_region(env, targets, per_dim, lengths, settings.after, "error_"),
            **bayes_floor(env, held, targets, settings)}


def breakdown(env: Any, settings: Table2Settings = Table2Settings()) -> table2.Breakdown:
    """spots' extra Table II fields: the error by region and the Bayes floor (``error_by_region``, ``floor_*``)."""
    return functools.partial(_breakdown, env, settings)


def evaluate_collector(env: Any, train, held, config: cp.ContextPredictionConfig, seed: int,
                       settings: Table2Settings = Table2Settings()) -> dict[str, Any]:
    """Train and score one collector's context model on spots; a JSON-ready record."""
    return table2.evaluate_collector(train, held, uniform_reference(env), config, seed, settings,
                                     breakdown=breakdown(env, settings))
