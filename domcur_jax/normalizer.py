"""Running mean/variance statistics (parallel Welford merge) used to normalise inputs.

One ``RunningStats`` serves observations, actions, model targets and returns alike.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningStats:
    mean: jax.Array
    var: jax.Array
    count: jax.Array  # float scalar: number of samples merged so far

    @classmethod
    def create(cls, size: int | tuple[int, ...] = ()) -> "RunningStats":
        shape = (size,) if isinstance(size, int) else tuple(size)
        return cls(mean=jnp.zeros(shape), var=jnp.ones(shape), count=jnp.zeros(()))

    def merge(self, samples: jax.Array, weights: jax.Array | None = None) -> "RunningStats":
        """Merge a batch ``samples[..., *shape]`` (leading axes are samples).

        ``weights`` (leading-axes shape, 0 or 1) drops masked samples, e.g. non-finite
        episodes; a batch with no weight leaves the statistics unchanged.
        """
        event_ndim = self.mean.ndim
        flat = samples.reshape((-1,) + samples.shape[samples.ndim - event_ndim :])
        w = jnp.ones(flat.shape[0]) if weights is None else weights.reshape(-1).astype(flat.dtype)
        w_b = w.reshape((-1,) + (1,) * event_ndim)
        flat = jnp.where(w_b > 0, flat, 0.0)
        n = jnp.sum(w)
        safe_n = jnp.maximum(n, 1.0)
        batch_mean = jnp.sum(w_b * flat, axis=0) / safe_n
        batch_var = jnp.sum(w_b * (flat - batch_mean) ** 2, axis=0) / safe_n
        total = self.count + n
        safe_total = jnp.maximum(total, 1.0)
        delta = batch_mean - self.mean
        mean = self.mean + delta * n / safe_total
        # Before the first batch ``var`` holds the neutral 1; it carries no weight.
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / safe_total
        var = jnp.where(total > 0, m2 / safe_total, self.var)
        keep = n > 0
        return RunningStats(
            mean=jnp.where(keep, mean, self.mean),
            var=jnp.where(keep, var, self.var),
            count=total,
        )

    @property
    def std(self) -> jax.Array:
        # A floor keeps constant dimensions (e.g. a coordinate that never moved) from
        # blowing up to 1/0 once normalised.
        return jnp.sqrt(jnp.maximum(self.var, 1e-6))

    def normalize(self, x: jax.Array) -> jax.Array:
        return (x - self.mean) / self.std

    def denormalize(self, x: jax.Array) -> jax.Array:
        return x * self.std + self.mean
