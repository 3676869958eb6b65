"""The Bayes-optimal next-state predictor of spots: Table II's floor for a collector's context.

Table II (``context_prediction``) asks a model that has read the first n transitions of a
collector's episode to predict reference transitions (s_k, a_k, s'_k) of the same domain. On
spots the law of s' is known exactly (``envs/spots.py``): the position x', y' is a deterministic
function of (s, a) (``env.next_position``), and alpha' ~ N(m(p') + w(p') . xi, var(p')) with the
loading w and offset m of the position p' (``env.alpha_mean_and_var``). So the predictor with the
least expected squared error given what a model sees is

    x', y' = next_position(s_k, a_k),    alpha' = m(p') + w(p') . E[xi | context, s_k],

where the posterior (``bayes_spots``) combines the context's observations obs[0..n] with the
target's own state s_k: its alpha is an observation of xi too, and Table II's model reads
(s_k, a_k). Its squared error is the least any model can reach on the same targets, and how it
changes with the context is all a collector's data can be worth in Table II.

``use_target_state=False`` leaves s_k's alpha out (the posterior of the context alone): the
floor of a model that could not read the target's alpha.
"""
from __future__ import annotations

import functools
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax.evaluation import bayes_spots
from domcur_jax.evaluation.context_prediction import ReferenceTargets
from domcur_jax.evaluation.dataset import IndependentTransitions


@functools.partial(jax.jit, static_argnums=(0, 4))
def _predict(env: Any, obs: jax.Array, counts: jax.Array, targets: ReferenceTargets,
             use_target_state: bool) -> jax.Array:
    def episode(obs, s, a):
        info, shift, _ = bayes_spots.observation_terms(env, obs)  # (T+1, xi)
        used = jnp.arange(obs.shape[0])[None, :] <= counts[:, None]  # (M, T+1)
        precision = jnp.where(used[..., None], info[None], 0.0).sum(axis=1)  # (M, xi)
        scaled_loc = jnp.where(used[..., None], shift[None], 0.0).sum(axis=1)
        t_info, t_shift, _ = bayes_spots.observation_terms(env, s)  # (K, xi)
        if use_target_state:
            precision = precision[:, None] + t_info[None]  # (M, K, xi)
            scaled_loc = scaled_loc[:, None] + t_shift[None]
        else:
            shape = (counts.shape[0], s.shape[0], precision.shape[-1])
            precision = jnp.broadcast_to(precision[:, None], shape)
            scaled_loc = jnp.broadcast_to(scaled_loc[:, None], shape)
        informed = precision > 0
        loc = jnp.where(informed, scaled_loc / jnp.where(informed, precision, 1.0), 0.0)
        post = bayes_spots.TruncatedNormalPosterior(
            loc=loc, precision=precision, low=jnp.full_like(loc, env.xi_low), high=jnp.full_like(loc, env.xi_high),
            count=informed.astype(jnp.int32))
        xi_mean = bayes_spots.mean(post)  # (M, K, xi)
        position = jax.vmap(env.next_position)(s[:, :2], a)  # (K, 2)
        alpha = jax.vmap(jax.vmap(lambda p, x: env.alpha_mean_and_var(p, x)[0]), in_axes=(None, 0))(position, xi_mean)
        return jnp.concatenate([jnp.broadcast_to(position, alpha.shape + (2,)), alpha[..., None]], axis=-1)

    return jax.vmap(episode)(obs, targets.obs, targets.actions)


def predicted_next_states(env: Any, context_obs, counts: Sequence[int], targets: ReferenceTargets,
                          use_target_state: bool = True, chunk: int = 256) -> np.ndarray:
    """The Bayes-optimal s'_k (N, len(counts), K, 3) of each episode's targets.

    context_obs: (N, O, 3) each episode's observations in order (a chained episode's obs
                 (N, T+1, 3), or ``IndependentTransitions.observations()``);
    counts:      per context length, the index of the last observation it has seen (obs[0..c]),
                 ``context_observations`` turns transition counts into these;
    targets:     K reference transitions per episode, fields (N, K, size).
    """
    context_obs = np.asarray(context_obs, np.float32)
    if context_obs.ndim != 3 or context_obs.shape[-1] != 3 or context_obs.shape[0] != np.shape(targets.obs)[0]:
        raise ValueError(f"context_obs must have shape (N={np.shape(targets.obs)[0]}, O, 3), got {context_obs.shape}")
    counts = [int(c) for c in counts]
    if any(not -1 <= c < context_obs.shape[1] for c in counts):
        raise ValueError(f"counts must lie in -1..{context_obs.shape[1] - 1} (-1: no observation), got {counts}")
    counts_array = jnp.asarray(counts, jnp.int32)
    parts = []
    for start in range(0, context_obs.shape[0], chunk):
        index = np.arange(start, min(start + chunk, context_obs.shape[0]))
        parts.append(np.asarray(_predict(env, jnp.asarray(context_obs[index]), counts_array,
                                         targets.take(index), bool(use_target_state))))
    return np.concatenate(parts)


def context_observations(data, lengths: Sequence[int]) -> tuple[np.ndarray, list[int]]:
    """A collector's episodes as (observations (N, O, 3), the last observation index seen after
    each of ``lengths`` transitions). Chained: n transitions end at obs[n]. Independent: they are
    the first 2n observations s_0, s'_0, ..., s'_{n-1} (index 2n - 1; -1 for none)."""

    if isinstance(data, IndependentTransitions):
        return data.observations(), [2 * int(n) - 1 for n in lengths]
    return np.asarray(data.obs), [int(n) for n in lengths]


def squared_errors(env: Any, data, targets: ReferenceTargets, lengths: Sequence[int],
                   use_target_state: bool = True) -> np.ndarray:
    """(N, len(lengths), K, 3) squared error of the Bayes-optimal prediction per dimension, in
    env units: the same layout as ``context_prediction.squared_errors`` (so ``mean_error`` and
    ``spots_reference.errors_by_region`` apply)."""
    obs, counts = context_observations(data, lengths)
    pred = predicted_next_states(env, obs, counts, targets, use_target_state)
    return (pred - np.asarray(targets.next_obs, np.float64)[:, None]) ** 2
