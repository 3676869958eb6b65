"""Prediction heads of the BKF: f(s, a, phi) -> normalised Delta s.

A head maps the normalised model input x = (s, a) and a belief phi = (mu, log P) to a
prediction. Two heads share one interface, so the BKF and its losses never ask which one
they hold:

- ``AffineHead``: f = b(x) + C(x) mu, one MLP giving b and C. Affine in the belief mean,
  so a loss can score every (belief, target) pair exactly with a few matrix products.
  It cannot express an effect that is a non-linear function of the latent at a given x
  (a box that changes the next state only when mu puts it under the hand).
- ``MLPHead``: f = MLP(x, mu, log P). Any function of the belief; the losses score a
  random subsample of (belief, target) pairs, an unbiased estimate of the same mean.

Every head provides
- ``init(key, input_size)``: network parameters;
- ``given_input(params, x)``: a function (mean, log_var) -> prediction for that x;
- ``error_given_input(params, x, target)``: a function (mean, log_var) -> squared error,
  so the pre- and post-update errors of one transition share what depends on x alone;
- ``window_errors(params, x, target, means, log_vars)``: errors of target n (N,) under
  each of its W beliefs (N, W, latent) -> (N, W);
- ``mean_pair_error(params, x, target, means, log_vars, key, num_pairs)``: the mean
  squared error over every pair of K beliefs and N targets;
- ``mean_past_error(params, x, target, means, log_vars, count, key)``: the mean over all
  pairs (k, n) with k < count[n] (the beliefs of target n's past, a prefix of the sorted
  beliefs), each pair weighted equally.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import jax
import jax.numpy as jnp

from domcur_jax.networks import MLP

PREDICTION_HEADS = ("affine", "mlp")

Predictor = Callable[[jax.Array, jax.Array], jax.Array]


def _squared_error(target: jax.Array, prediction: jax.Array) -> jax.Array:
    return jnp.sum((target - prediction) ** 2, axis=-1)


@dataclasses.dataclass(frozen=True)
class AffineHead:
    obs_size: int
    latent_size: int
    hidden: Sequence[int]

    @property
    def _net(self) -> MLP:
        return MLP(tuple(self.hidden), self.obs_size * (1 + self.latent_size), output_scale=0.1)

    def init(self, key: jax.Array, input_size: int) -> dict:
        return self._net.init(key, jnp.zeros(input_size))

    def coefficients(self, params: dict, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(b, C): (..., obs) and (..., obs, latent)."""
        b, c = jnp.split(self._net.apply(params, x), [self.obs_size], axis=-1)
        return b, c.reshape(c.shape[:-1] + (self.obs_size, self.latent_size))

    def given_input(self, params: dict, x: jax.Array) -> Predictor:
        b, c = self.coefficients(params, x)
        return lambda mean, log_var: b + jnp.einsum("...ol,...l->...o", c, mean)

    def error_given_input(self, params: dict, x: jax.Array, target: jax.Array) -> Predictor:
        b, c = self.coefficients(params, x)
        return lambda mean, log_var: _squared_error(target - b, jnp.einsum("...ol,...l->...o", c, mean))

    def window_errors(self, params, x, target, means, log_vars) -> jax.Array:
        b, c = self.coefficients(params, x)
        return _squared_error((target - b)[:, None], jnp.einsum("nol,nwl->nwo", c, means))

    def _quadratic_terms(
        self, params: dict, x: jax.Array, target: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Target n's squared error as a quadratic in mu: with e_n = target_n - b_n,
        ||e_n - C_n mu||^2 = e_n.e_n - 2 mu.(C_n^T e_n) + mu^T (C_n^T C_n) mu.
        Returns (e.e (N,), C^T e (N, L), C^T C (N, L, L)); scoring many beliefs then takes
        matrix products instead of a (beliefs, targets, obs) tensor of predictions."""
        b, c = self.coefficients(params, x)
        residual = target - b
        return (
            jnp.sum(residual**2, axis=-1),
            jnp.einsum("nol,no->nl", c, residual),
            jnp.einsum("nol,nom->nlm", c, c),
        )

    def mean_pair_error(self, params, x, target, means, log_vars, key, num_pairs) -> jax.Array:
        """Exact: every one of the K x N pairs (``key`` and ``num_pairs`` are not used)."""
        ee, ce, cc = self._quadratic_terms(params, x, target)
        latent = means.shape[-1]
        outer = (means[:, :, None] * means[:, None, :]).reshape(-1, latent * latent)  # (K, L*L)
        errors = ee[None] - 2.0 * means @ ce.T + outer @ cc.reshape(-1, latent * latent).T  # (K, N)
        return jnp.mean(errors)

    def mean_past_error(self, params, x, target, means, log_vars, count, key) -> jax.Array:
        """Exact, from prefix sums of mu and mu mu^T over the sorted beliefs: O(K + N)."""
        ee, ce, cc = self._quadratic_terms(params, x, target)

        def sum_over_past_beliefs(v: jax.Array) -> jax.Array:  # (K, ...) -> (N, ...)
            return jnp.concatenate([jnp.zeros_like(v[:1]), jnp.cumsum(v, axis=0)])[count]

        total = (
            jnp.sum(count * ee)
            - 2.0 * jnp.sum(sum_over_past_beliefs(means) * ce)
            + jnp.sum(sum_over_past_beliefs(means[:, :, None] * means[:, None, :]) * cc)
        )
        return total / jnp.maximum(jnp.sum(count), 1)


@dataclasses.dataclass(frozen=True)
class MLPHead:
    obs_size: int
    latent_size: int
    hidden: Sequence[int]

    @property
    def _net(self) -> MLP:
        return MLP(tuple(self.hidden), self.obs_size, output_scale=0.1)

    def init(self, key: jax.Array, input_size: int) -> dict:
        return self._net.init(key, jnp.zeros(input_size + 2 * self.latent_size))

    def given_input(self, params: dict, x: jax.Array) -> Predictor:
        def predict(mean: jax.Array, log_var: jax.Array) -> jax.Array:
            shape = jnp.broadcast_shapes(x.shape[:-1], mean.shape[:-1])
            inputs = [jnp.broadcast_to(v, shape + v.shape[-1:]) for v in (x, mean, log_var)]
            return self._net.apply(params, jnp.concatenate(inputs, axis=-1))

        return predict

    def error_given_input(self, params: dict, x: jax.Array, target: jax.Array) -> Predictor:
        predict = self.given_input(params, x)
        return lambda mean, log_var: _squared_error(target, predict(mean, log_var))

    def window_errors(self, params, x, target, means, log_vars) -> jax.Array:
        return _squared_error(target[:, None], self.given_input(params, x[:, None])(means, log_vars))

    def mean_pair_error(self, params, x, target, means, log_vars, key, num_pairs) -> jax.Array:
        """Unbiased: ``num_pairs`` pairs with the target and the belief drawn uniformly."""
        k_belief, k_target = jax.random.split(key)
        k = jax.random.randint(k_belief, (num_pairs,), 0, means.shape[0])
        n = jax.random.randint(k_target, (num_pairs,), 0, x.shape[0])
        prediction = self.given_input(params, x[n])(means[k], log_vars[k])
        return jnp.mean(_squared_error(target[n], prediction))

    def mean_past_error(self, params, x, target, means, log_vars, count, key) -> jax.Array:
        """Unbiased: one past belief drawn per target, the target weighted by its count."""
        k = jnp.floor(jax.random.uniform(key, count.shape) * count).astype(jnp.int32)
        k = jnp.clip(k, 0, means.shape[0] - 1)
        errors = _squared_error(target, self.given_input(params, x)(means[k], log_vars[k]))
        return jnp.sum(count * errors) / jnp.maximum(jnp.sum(count), 1)


def make_head(kind: str, obs_size: int, latent_size: int, hidden: Sequence[int]) -> AffineHead | MLPHead:
    heads = {"affine": AffineHead, "mlp": MLPHead}
    if kind not in heads:
        raise ValueError(f"unknown prediction head {kind!r}; allowed: {', '.join(PREDICTION_HEADS)}")
    return heads[kind](obs_size, latent_size, tuple(hidden))
