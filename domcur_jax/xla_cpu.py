"""XLA:CPU compiler flags for MuJoCo-MJX physics, set before JAX starts its backend; and
``add_flags``, the one place that edits ``XLA_FLAGS`` (``domcur_jax.xla_flags`` adds XLA:GPU's
deterministic operations through it).

With XLA:CPU's fusion emitters on (the default), an MJX step inside a loop (every rollout
is a ``lax.scan`` of steps) can run some 100x slower than with them off, depending on the
data: a findbox arm holding still or tracking a smooth path, not one driven by random
actions. Pure-JAX work runs faster with them on (spots' whole train_step 1.13x), so
the flag is set only for MJX environments, and only where no accelerator plugin of jaxlib is
installed: the CPU flag does nothing there, and an XLA that does not know it aborts at start.
"""
from __future__ import annotations

import importlib.metadata
import os
import pkgutil
import warnings
from typing import Sequence

from jax._src import xla_bridge

MJX_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)


class FlagsTooLate(RuntimeError):
    """JAX's backend already started: XLA read ``XLA_FLAGS`` then, so flags added now cannot apply."""


def flag_values(xla_flags: str) -> dict[str, str]:
    """name -> value of each flag an ``XLA_FLAGS`` string names (``--name=value``; a bare
    ``--name`` has the value "")."""
    return dict((f.split("=", 1) + [""])[:2] for f in xla_flags.split())


def add_flags(flags: Sequence[str]) -> list[str]:
    """Append to ``XLA_FLAGS`` those of ``flags`` that it does not name yet (a flag the user
    set keeps the user's value, and none is named twice); returns the flags added.
    Raises ``FlagsTooLate`` (adding nothing) if some are missing and JAX's backend already started."""
    present = os.environ.get("XLA_FLAGS", "")
    named = flag_values(present)
    missing = [f for f in flags if f.split("=", 1)[0] not in named]
    if not missing:
        return []
    if xla_bridge.backends_are_initialized():
        raise FlagsTooLate(f"JAX's backend already started, so {' '.join(missing)} cannot apply")
    os.environ["XLA_FLAGS"] = " ".join(present.split() + missing)
    return missing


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
    try:
        add_flags(MJX_FLAGS)
    except FlagsTooLate as error:
        warnings.warn(f"{error}: MJX physics may run far slower on the CPU", stacklevel=2)
        return False
    return True
