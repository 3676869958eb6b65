"""Command-line entry points of domcur-jax: ``run`` (train), presets, summaries and plots."""
