"""Small flax.linen building blocks shared by the model, the policy and the evaluators."""
from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax


class MLP(nn.Module):
    """Fully connected network: ``hidden`` layers with ``activation``, then a linear output.

    ``output_scale`` scales the initial weights of the last layer (small values start a
    policy near zero mean, a model near "no change").
    """

    hidden: Sequence[int]
    out: int
    activation: Callable[[jax.Array], jax.Array] = nn.elu
    output_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = self.activation(nn.Dense(width)(x))
        init = nn.initializers.variance_scaling(self.output_scale**2, "fan_in", "truncated_normal")
        return nn.Dense(self.out, kernel_init=init)(x)
