"""Spots' Table II reference: Uniform transitions drawn in given domains, and where they happen.

``uniform_targets`` draws K Uniform transitions (``collectors.uniform_transition``) for each
episode's xi. The i-th episode's transitions use keys folded from ``key`` and i alone, so two
collectors' i-th episodes get the same positions, actions and noise draws (only the xi-dependent
alpha means differ): common random numbers that make collector differences less noisy.

``transition_regions`` labels each transition by what decides its next state s' = (x', y',
alpha'): ``REGIONS`` = spot 0, spot 1, spot 2, honeypot (by the position of s', where alpha' is
drawn), wall (the arena's wall clipped the step: x', y' are not s + dt a) and elsewhere. The
spots and the honeypot lie farther than dt * action_limit from the wall with the default
geometry, so a step clipped by the wall never ends in one; should they overlap, a spot or the
honeypot takes precedence over the wall.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax.evaluation.collectors import uniform_transition
from domcur_jax.evaluation.context_prediction import ReferenceTargets

REGIONS = ("spot 0", "spot 1", "spot 2", "honeypot", "wall", "elsewhere")
WALL, ELSEWHERE = 4, 5


@functools.partial(jax.jit, static_argnums=(0, 3))
def _draw(env: Any, xi: jax.Array, key: jax.Array, count: int):
    def episode(i, x):
        keys = jax.random.split(jax.random.fold_in(key, i), count)
        return jax.vmap(lambda k: uniform_transition(env, k, x))(keys)

    return jax.vmap(episode)(jnp.arange(xi.shape[0]), xi)


def uniform_targets(env: Any, xi, key: jax.Array, count: int) -> ReferenceTargets:
    """``count`` Uniform transitions in each domain ``xi (N, xi_size)``: each field (N, count, size)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    s, a, s2 = jax.device_get(_draw(env, jnp.asarray(xi, jnp.float32), key, int(count)))
    return ReferenceTargets(np.asarray(s, np.float32), np.asarray(a, np.float32), np.asarray(s2, np.float32))


def transition_regions(env: Any, obs, actions, next_obs) -> np.ndarray:
    """Region index (into ``REGIONS``) of each transition; inputs (..., size), output (...)."""
    obs, actions, next_obs = (np.asarray(x, np.float64) for x in (obs, actions, next_obs))
    region = np.asarray(jax.vmap(env.region)(jnp.asarray(next_obs[..., :2].reshape(-1, 2), jnp.float32)))
    region = region.reshape(next_obs.shape[:-1])
    a = np.clip(actions, -env.action_limit, env.action_limit)
    free = obs[..., :2] + env.dt * a
    clipped = np.any(np.abs(free) > env.arena_half_width, axis=-1)
    return np.where(region >= 0, region, np.where(clipped, WALL, ELSEWHERE)).astype(np.int64)


def errors_by_region(squared: np.ndarray, regions: np.ndarray) -> dict[str, dict[str, float]]:
    """Per region of ``REGIONS``: the share of transitions, their mean squared error and its
    contribution (share x mean) to the overall mean; ``squared`` and ``regions`` of one shape."""
    squared, regions = np.asarray(squared, np.float64).ravel(), np.asarray(regions).ravel()
    out = {}
    for index, name in enumerate(REGIONS):
        mask = regions == index
        share = float(mask.mean())
        mean = float(squared[mask].mean()) if mask.any() else float("nan")
        out[name] = {"share": share, "mean": mean, "contribution": share * mean if mask.any() else 0.0}
    return out
