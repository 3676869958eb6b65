"""Speed and model-quality measurements; run each as ``python -m benchmarks.NAME``."""
