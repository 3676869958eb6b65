"""Shared test set-up: persistent XLA cache so repeated runs skip recompiling."""
from domcur_jax import compilation_cache

compilation_cache.enable()
