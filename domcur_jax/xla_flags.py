"""XLA:GPU's deterministic operations, for runs that repeat exactly: ``--deterministic`` of
``experiments.run`` and ``experiments.evaluate`` (docs/usage.md, "Reproducible GPU runs").

On a GPU the same program with the same seed can give other numbers from run to run. A
scatter-add whose indices collide (the gradient of a gather ``x[index]``, MJX's segment
sums) adds in the order its atomics land, and the autotuner picks the kernels it timed
fastest, which may differ between runs and round differently. ``--xla_gpu_deterministic_ops``
makes XLA:GPU rewrite colliding scatters into deterministic ones, take the first candidate
kernel instead of autotuning, and keep cuBLAS to deterministic algorithms. That costs speed.

XLA keeps one list of flags for every backend, so a jaxlib without a GPU knows the flag and
ignores it (tests/test_deterministic.py runs the command line with it on the CPU, whose runs
repeat exactly without it). Like every XLA flag, it goes through ``xla_cpu.add_flags`` before
JAX starts its backend.
"""
from __future__ import annotations

import os

from domcur_jax import xla_cpu

DETERMINISTIC_FLAGS = ("--xla_gpu_deterministic_ops=true",)
_ON = {"", "true", "1"}  # the values XLA reads as true for a boolean flag ("" for a bare --name)


def deterministic(xla_flags: str | None = None) -> bool:
    """Whether ``xla_flags`` (default: this process's ``XLA_FLAGS``) turn on every flag of
    ``DETERMINISTIC_FLAGS``."""
    values = xla_cpu.flag_values(os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags)
    return all(values.get(f.split("=", 1)[0], "false").lower() in _ON for f in DETERMINISTIC_FLAGS)


def use_deterministic_flags() -> list[str]:
    """Add ``DETERMINISTIC_FLAGS`` to ``XLA_FLAGS`` (those it does not name yet); returns the
    flags added. Raises ValueError if ``XLA_FLAGS`` turns one off (the user's value would
    stay), ``xla_cpu.FlagsTooLate`` if JAX's backend already started."""
    added = xla_cpu.add_flags(DETERMINISTIC_FLAGS)
    if not deterministic():
        raise ValueError(f"--deterministic needs {' '.join(DETERMINISTIC_FLAGS)}, but XLA_FLAGS turns it off "
                         f"({os.environ.get('XLA_FLAGS', '')})")
    return added
