"""XLA:CPU compiler flags for MuJoCo-MJX physics, set before JAX starts its backend.

With XLA:CPU's fusion emitters on (the default), an MJX step inside a loop (every rollout
is a ``lax.scan`` of steps) can run some 100x slower than with them off, depending on the
data: a findbox arm holding still or tracking a smooth path, not one driven by random
actions. Pure-JAX work runs faster with them on (spots' whole train_step 1.13x), so
the flag is set only for MJX environments, and only where no accelerator plugin of jaxlib is
installed: the CPU flag does nothing there, and an XLA that does not know it aborts at start
(benchmarks/HISTORY.md#mjx-on-the-cpu-fusion-emitters).
"""
from __future__ import annotations

import importlib.metadata
import os
import pkgutil
import warnings

from jax._src import xla_bridge

MJX_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)


def accelerator_plugins() -> list[str]:
    """The jaxlib accelerator plugins installed (JAX finds them by this entry-point group or as
    modules of ``jax_plugins``); none where ``JAX_PLATFORMS`` asks for the CPU alone."""
    if os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu":
        return []
    names = {e.name for e in importlib.metadata.entry_points(group="jax_plugins")}
    try:  # older plugins are modules of the jax_plugins namespace package instead
        import jax_plugins

        names |= {m.name for m in pkgutil.iter_modules(jax_plugins.__path__)}
    except ImportError:
        pass
    return sorted(names)


def use_mjx_flags() -> bool:
    """Add ``MJX_FLAGS`` to ``XLA_FLAGS`` (flags already named there are left as they are),
    unless an accelerator plugin is installed (then True: nothing to add).
    Returns False, with a warning, if JAX's backend already started: then they cannot apply."""
    if accelerator_plugins():
        return True
    present = os.environ.get("XLA_FLAGS", "").split()
    missing = [f for f in MJX_FLAGS if f.split("=")[0] not in {p.split("=")[0] for p in present}]
    if not missing:
        return True
    if xla_bridge.backends_are_initialized():
        warnings.warn(f"JAX's backend already started, so {' '.join(missing)} cannot apply: MJX physics "
                      "may run far slower on the CPU", stacklevel=2)
        return False
    os.environ["XLA_FLAGS"] = " ".join(present + missing)
    return True
