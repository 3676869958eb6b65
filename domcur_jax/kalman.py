"""The BKF's belief filter: a diagonal Kalman filter on a latent that is static, or a random
walk with process noise q, observed directly through measurements m_t of variance r_t.

``update`` is one step, which the rollout takes as each transition arrives. ``filter_beliefs``
gives every belief phi_0..phi_H of a whole sequence at once, in parallel over time, which is
what the model's training loss needs (docs/architecture.md, "The model"):

- q = 0: the posterior after t measurements is the product of the prior and t Gaussians, so
  its precision and precision-weighted mean are cumulative sums of the measurements' own,
  1/P_t = 1/P_0 + sum_i 1/r_i and mu_t / P_t = mu_0 / P_0 + sum_i m_i / r_i.
- q > 0: one step maps the variance by the Moebius transformation
  P -> ((r + q) P + q r) / (P + r), whose 2x2 matrices compose by matrix product, and the
  mean by the affine map mu -> (1 - K) mu + K m with K = P / (P + r); both compositions are
  associative, so ``jax.lax.associative_scan`` runs them in O(log H) sequential depth.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def update(
    mean: jax.Array, var: jax.Array, m: jax.Array, r: jax.Array, process_noise: float
) -> tuple[jax.Array, jax.Array]:
    """One filter step: K = P / (P + r), mu <- mu + K (m - mu), P <- (1 - K) P + q."""
    gain = var / (var + r)
    return mean + gain * (m - mean), (1.0 - gain) * var + process_noise


def filter_beliefs(
    prior_mean: jax.Array, prior_var: jax.Array, m: jax.Array, r: jax.Array, process_noise: float
) -> tuple[jax.Array, jax.Array]:
    """(means, vars), each (H+1, latent): the beliefs after 0..H of the measurements
    ``m, r (H, latent)``, equal to H ``update`` steps from the prior."""
    if process_noise == 0.0:
        mean, var = _static_posteriors(prior_mean, prior_var, m, r)
    else:
        mean, var = _random_walk_posteriors(prior_mean, prior_var, m, r, process_noise)
    return jnp.concatenate([prior_mean[None], mean]), jnp.concatenate([prior_var[None], var])


def filter_beliefs_stepwise(
    prior_mean: jax.Array, prior_var: jax.Array, m: jax.Array, r: jax.Array, process_noise: float
) -> tuple[jax.Array, jax.Array]:
    """``filter_beliefs`` as H sequential ``update`` steps: the reference the tests hold the
    parallel filter to, and what ``benchmarks.profile_step --filter stepwise`` times against it."""

    def step(belief, mr):
        new = update(*belief, *mr, process_noise)
        return new, new

    _, (mean, var) = jax.lax.scan(step, (prior_mean, prior_var), (m, r))
    return jnp.concatenate([prior_mean[None], mean]), jnp.concatenate([prior_var[None], var])


def _static_posteriors(prior_mean, prior_var, m, r):
    """Beliefs after 1..H measurements of a static latent, as cumulative sums in information form."""
    precision = 1.0 / prior_var + jnp.cumsum(1.0 / r, axis=0)
    weighted_mean = prior_mean / prior_var + jnp.cumsum(m / r, axis=0)
    return weighted_mean / precision, 1.0 / precision


def _random_walk_posteriors(prior_mean, prior_var, m, r, q):
    """Beliefs after 1..H measurements of a random-walk latent, by two associative scans."""
    # Step t's variance map as the Moebius matrix [[r + q, q r], [1, r]], entries (H, latent).
    moebius = (r + q, q * r, jnp.ones_like(r), r)

    def then(earlier, later):  # the matrix of `later` after `earlier`, rescaled (maps are scale-free)
        a1, b1, c1, d1 = earlier
        a2, b2, c2, d2 = later
        a, b, c, d = a2 * a1 + b2 * c1, a2 * b1 + b2 * d1, c2 * a1 + d2 * c1, c2 * b1 + d2 * d1
        scale = a + b + c + d  # every entry is positive
        return a / scale, b / scale, c / scale, d / scale

    a, b, c, d = jax.lax.associative_scan(then, moebius)
    var = (a * prior_var + b) / (c * prior_var + d)
    var_before = jnp.concatenate([prior_var[None], var[:-1]])  # P_{t-1}, which step t's gain uses
    gain = var_before / (var_before + r)

    def affine_then(earlier, later):  # mu -> scale * mu + shift, `later` after `earlier`
        s1, t1 = earlier
        s2, t2 = later
        return s2 * s1, s2 * t1 + t2

    scale, shift = jax.lax.associative_scan(affine_then, (1.0 - gain, gain * m))
    return scale * prior_mean + shift, var
