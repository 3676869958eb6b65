"""Table II on spots for one collector and seed: adapt on the collector's episode, predict
Uniform transitions of the same domain (``context_prediction``), and say where the error comes from.

Per collector: a ``ContextPredictor`` is trained on the collector's train-split episodes with
``train_targets`` Uniform transitions per episode (drawn for its xi) and scored on the held-out
episodes with ``test_targets`` fresh Uniform transitions each. The number reported is the squared
error of the predicted next state in the env's units summed over x, y and alpha, averaged over
targets and episodes, after observing ``after`` transitions of the collector's episode; the
record also has the curve over context lengths, the error per state dimension and per region
(``spots_reference.REGIONS``) and the model's validation curve.

The targets' keys depend on the seed and the episode index only (``TARGET_KEYS``), so at one
seed every collector is tested on the same positions, actions and noise draws.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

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


def evaluate_collector(env: Any, train, held, config: cp.ContextPredictionConfig, seed: int,
                       settings: Table2Settings = Table2Settings()) -> dict[str, Any]:
    """Train and score one collector's context model; a JSON-ready record (see the module docstring)."""
    steps = held.episode_length
    if not 0 <= settings.after <= steps:
        raise ValueError(f"after={settings.after} needs 0 <= after <= T = {steps}")
    train_targets = uniform_targets(env, train.xi, target_key(seed, "train"), settings.train_targets)
    test_targets = uniform_targets(env, held.xi, target_key(seed, "test"), settings.test_targets)
    model = cp.train_context_predictor(train, train_targets, config)
    lengths = curve_lengths(steps, settings.after)
    per_dim = cp.squared_errors(model, held, test_targets, lengths)  # (N, M, K, obs)
    curve = cp.mean_error(per_dim, held.weights)
    at = per_dim[:, lengths.index(settings.after)]  # (N, K, obs)
    regions = transition_regions(env, test_targets.obs, test_targets.actions, test_targets.next_obs)
    v = model.validation
    return {
        "error_after": float(curve[lengths.index(settings.after)]),
        "curve_lengths": lengths,
        "error_vs_n": [float(x) for x in curve],
        "error_by_dim": [float(x) for x in at.mean(axis=(0, 1))],
        "error_by_region": errors_by_region(at.sum(axis=-1), regions),
        "best_step": int(v.best_step),
        "updates_run": int(v.updates_run),
        "validation_steps": [int(x) for x in np.asarray(v.steps)],
        "validation_losses": [float(x) for x in np.asarray(v.losses)],
    }
