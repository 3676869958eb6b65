"""How a per-environment function is applied to a batch of environments.

On accelerators ``jax.vmap`` is the right tool. On the CPU, MJX physics under ``vmap``
runs far slower than a sequential ``lax.map`` (DESIGN.md §11: ~16x at 16 envs), while
cheap pure-JAX environments vectorise well. Modes:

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
        return lambda *args: jax.lax.map(lambda xs: fn(*xs), args, batch_size=chunk)
    raise ValueError(f"batching mode {mode!r} must be resolved first; allowed: vmap, map, map_vmap")
