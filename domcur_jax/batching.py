"""How a per-environment function is applied to a batch of environments.

On accelerators ``jax.vmap`` is the right tool. On the CPU, MJX physics under ``vmap``
runs far slower than a sequential ``lax.map``, while cheap pure-JAX environments
vectorise well. Modes:

- ``vmap``: one vectorised call;
- ``map``: ``jax.lax.map``, one environment at a time;
- ``map_vmap``: ``jax.lax.map`` over chunks of ``chunk`` environments, each vmapped;
- ``auto``: ``vmap`` on GPU/TPU; on the CPU, the environment's own
  ``preferred_cpu_batching`` (``vmap`` for pure-JAX envs unless it says otherwise).
"""
from __future__ import annotations

from typing import Any, Callable

import jax

BATCHING_MODES = ("auto", "vmap", "map", "map_vmap")


def resolve(mode: str, env: Any, backend: str | None = None) -> str:
    if mode not in BATCHING_MODES:
        raise ValueError(f"unknown env_batching {mode!r}; allowed: {', '.join(BATCHING_MODES)}")
    if mode != "auto":
        return mode
    backend = backend or jax.default_backend()
    if backend != "cpu":
        return "vmap"
    return getattr(env, "preferred_cpu_batching", "vmap")


def batched(fn: Callable, mode: str, chunk: int = 8) -> Callable:
    """``fn`` over a leading batch axis of every argument, in the resolved ``mode``."""
    if mode == "vmap":
        return jax.vmap(fn)
    if mode == "map":
        return lambda *args: jax.lax.map(lambda xs: fn(*xs), args)
    if mode == "map_vmap":
        return _map_of_vmap(fn, chunk)
    raise ValueError(f"batching mode {mode!r} must be resolved first; allowed: vmap, map, map_vmap")


def _map_of_vmap(fn: Callable, chunk: int) -> Callable:
    """``lax.map`` over chunks of ``chunk`` environments, ``vmap`` inside each chunk.

    Written out rather than ``lax.map(..., batch_size=chunk)``: that reshapes outputs with
    a ``-1`` dimension, which fails on the zero-size arrays MJX keeps in ``mjx.Data``.
    """

    def apply(*args: Any) -> Any:
        n = jax.tree.leaves(args)[0].shape[0]
        if n % chunk:
            raise ValueError(
                f"map_vmap batching needs the batch ({n}) to be a multiple of env_batching_chunk ({chunk})"
            )
        split = lambda x: x.reshape((n // chunk, chunk) + x.shape[1:])  # noqa: E731
        out = jax.lax.map(lambda xs: jax.vmap(fn)(*xs), jax.tree.map(split, args))
        return jax.tree.map(lambda y: y.reshape((n,) + y.shape[2:]), out)

    return apply
