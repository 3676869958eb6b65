"""Seeds trained as one vmapped train_step: their keys, and ``SeedBatch``, how the training
loop steps one run or a batch of seeds alike."""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp


def seed_keys(seeds: Sequence[int]):
    """(len(seeds), 2) keys; row i is ``jax.random.PRNGKey(seeds[i])``, the key of ``--seed s``."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)))


def batched(init_fn: Callable, train_step: Callable) -> tuple[Callable, Callable]:
    """``init(keys)`` and ``step(ts)`` over a leading seed axis: one compile for all seeds;
    the step donates its input state, as make_train's does."""
    return jax.jit(jax.vmap(init_fn)), jax.jit(jax.vmap(train_step), donate_argnums=0)


def seed_slice(tree: Any, i: int) -> Any:
    """Seed ``i``'s part of a batched pytree (state, metrics or rollout)."""
    return jax.tree.map(lambda x: x[i], tree)


_device_seed_slice = jax.jit(seed_slice)  # i traced: one compile serves every seed


@dataclasses.dataclass(frozen=True)
class SeedBatch:
    """The runs one training loop steps: one plain train_step, or a vmapped batch of seeds."""

    init: Callable  # keys (K, 2) -> state (batched: leading K axis)
    step: Callable  # state -> (state, metrics)
    is_batch: bool

    @classmethod
    def build(cls, init_fn: Callable, train_step: Callable, is_batch: bool) -> SeedBatch:
        if is_batch:
            return cls(*batched(init_fn, train_step), True)
        return cls(lambda keys: init_fn(keys[0]), train_step, False)

    def split(self, tree: Any, count: int) -> list:
        """Each run's part of a tree of device arrays (``count`` of them), each sliced in one
        compiled call rather than one dispatch per leaf."""
        return [_device_seed_slice(tree, i) for i in range(count)] if self.is_batch else [tree]

    def split_host(self, tree: Any, count: int) -> list:
        """The same for a tree on the host (numpy arrays): plain indexing."""
        return [seed_slice(tree, i) for i in range(count)] if self.is_batch else [tree]

    def join(self, trees: list) -> Any:
        """The runs' trees as the loop steps them (stacked along the seed axis)."""
        return jax.tree.map(lambda *xs: jnp.stack(xs), *trees) if self.is_batch else trees[0]
