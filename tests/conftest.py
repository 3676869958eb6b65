"""Shared test set-up: persistent XLA cache so repeated runs skip recompiling; the tests that
step MuJoCo-MJX physics are marked ``mjx`` and, run as ``pytest -m mjx``, get the XLA:CPU
flags the command-line tools give MJX envs (``domcur_jax.xla_cpu``), which other code runs
slower with: the README's test command runs ``-m "not mjx"`` and ``-m mjx`` as two processes."""
import os

from domcur_jax import compilation_cache, xla_cpu

compilation_cache.enable()

# The tests compile far more than they run: without LLVM's optimisations XLA:CPU compiles
# them about a third faster. The few long trainings ask for them back per function
# (``compiler_options=FULL_OPTIMISATION``). Subprocesses inherit the flag through XLA_FLAGS
# (benchmarks/HISTORY.md#the-test-suites-time-cpu).
FAST_COMPILE_FLAG = "--xla_backend_optimization_level=0"
FULL_OPTIMISATION = {"xla_backend_optimization_level": 3}


def pytest_configure(config):
    config.addinivalue_line("markers", "mjx: steps MuJoCo-MJX physics (run with -m mjx for its XLA:CPU flags)")
    if FAST_COMPILE_FLAG.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {FAST_COMPILE_FLAG}".strip()
    if config.getoption("markexpr", "").strip() == "mjx":
        xla_cpu.use_mjx_flags()
