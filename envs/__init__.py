"""Environments for domcur-jax and their registry.

``envs.make(name, **overrides)`` builds one by name; overrides replace fields of the
environment's configuration dataclass. Modules are imported lazily so that the pure-JAX
``spots`` environment does not pull in MuJoCo.
"""
from __future__ import annotations

import importlib
from typing import Any

from envs.base import Env, EnvState

# name -> (module, class); modules are imported on first use.
_REGISTRY: dict[str, tuple[str, str]] = {
    "spots": ("envs.spots", "SpotsAndHoneypots"),
    "fetchslide": ("envs.fetch_slide", "FetchSlide"),
    "findbox": ("envs.panda_findbox", "PandaFindBox"),
    "scene": ("envs.scene", "SceneEnv"),  # any MJCF: envs.make("scene", scene="my.toml")
}


def register(name: str, module: str, class_name: str) -> None:
    """Add an environment to the registry (for user-defined environments)."""
    _REGISTRY[name] = (module, class_name)


def names() -> list[str]:
    return sorted(_REGISTRY)


def env_class(name: str) -> type[Env]:
    """The class of environment ``name`` (its module imported); unknown names raise ValueError."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown environment {name!r}; allowed: {', '.join(names())}")
    module, class_name = _REGISTRY[name]
    return getattr(importlib.import_module(module), class_name)


def make(name: str, **overrides: Any) -> Env:
    """Build the environment ``name``; unknown names or options raise ValueError."""
    return env_class(name).from_overrides(**overrides)


__all__ = ["Env", "EnvState", "env_class", "make", "names", "register"]
