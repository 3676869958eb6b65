"""Shared test set-up: persistent XLA cache so repeated runs skip recompiling; the tests that
step MuJoCo-MJX physics are marked ``mjx`` and, run as ``pytest -m mjx``, get the XLA:CPU
flags the command-line tools give MJX envs (``domcur_jax.xla_cpu``), which other code runs
slower with: the README's test command runs ``-m "not mjx"`` and ``-m mjx`` as two processes."""
from domcur_jax import compilation_cache, xla_cpu

compilation_cache.enable()


def pytest_configure(config):
    config.addinivalue_line("markers", "mjx: steps MuJoCo-MJX physics (run with -m mjx for its XLA:CPU flags)")
    if config.getoption("markexpr", "").strip() == "mjx":
        xla_cpu.use_mjx_flags()
