"""domcur-jax: domain-curious exploration policies trained end to end in JAX.

Modules: ``bkf`` (the backprop-Kalman-filter dynamics model), ``rewards``, ``ppo``,
``buffer`` (device-resident episode ring), ``train`` (the fused Algorithm-1 step),
``checkpoint`` and ``compilation_cache``.
"""
__version__ = "0.1.0"
