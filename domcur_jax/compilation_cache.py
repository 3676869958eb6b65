"""Turn on JAX's persistent compilation cache (compiles are slow on the CPU)."""
from __future__ import annotations

import os
from pathlib import Path

import jax

DEFAULT_CACHE_DIR = Path(os.environ.get("DOMCUR_JAX_CACHE", Path.home() / ".cache" / "domcur_jax" / "xla"))


def enable(cache_dir: str | os.PathLike | None = None) -> Path:
    """Cache every compiled executable (even quick ones) under ``cache_dir``; returns it."""
    path = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path
