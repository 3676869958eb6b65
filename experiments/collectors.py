"""The evaluation's collectors per env: a registry from name to a label and a builder.

``experiments.evaluate`` runs them; ``experiments.run --help`` lists them. Each entry's
``build(sources)`` returns ``collect(env, num_episodes, key) -> (data, info)``
(``domcur_jax.evaluation.collectors`` and ``arm_collectors``; info is the per-step record, (N, T) each). Entries are
kept in the paper's row order. ``register`` adds one, e.g. a new baseline.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Mapping

from domcur_jax.evaluation import arm_collectors as A
from domcur_jax.evaluation import collectors as C
from experiments.run_dir import TrainedRun, load_policy, read_run

# The learned collectors, in the order they are trained (curiosity reuses domain curiosity's warm-up).
POLICY_METHODS = ("domain_curiosity", "curiosity", "task")
# The collector whose held-out data every next-state model is tested on (Table II).
REFERENCE = {"spots": "uniform", "fetchslide": "task", "findbox": "box_reach", "scene": "random"}
Collect = Callable[[Any, int, Any], tuple[Any, dict]]


@dataclasses.dataclass(frozen=True)
class Sources:
    """What builders may draw on: the restored policies and the preset's random-action std."""

    policies: Mapping[str, TrainedRun]  # method -> a restored policy (config and ts)
    random_action_std: float


@dataclasses.dataclass(frozen=True)
class CollectorEntry:
    label: str  # its row in the tables and figures
    build: Callable[[Sources], Collect]
    policy: str | None = None  # the method whose trained policy it runs, if any


def _policy(method: str, label: str) -> CollectorEntry:
    def build(sources: Sources) -> Collect:
        run = sources.policies[method]
        return lambda env, n, key: C.collect_policy(env, run.config, run.ts, n, key, return_info=True)

    return CollectorEntry(label, build, policy=method)


def _random(label: str, sigma: float | None = None) -> CollectorEntry:
    """Gaussian actions of std ``sigma`` (None: the preset's ``random_action_std``)."""

    def build(sources: Sources) -> Collect:
        std = sources.random_action_std if sigma is None else sigma
        return lambda env, n, key: C.collect_random(env, std, n, key, return_info=True)

    return CollectorEntry(label, build)


def _fixed(label: str, fn: Callable, with_info: bool = True) -> CollectorEntry:
    """A collector that needs nothing but the env: ``fn(env, num_episodes, key)`` of
    ``domcur_jax.evaluation.collectors`` or ``arm_collectors``."""

    def build(sources: Sources) -> Collect:
        if with_info:
            return lambda env, n, key: fn(env, n, key, return_info=True)
        return lambda env, n, key: (fn(env, n, key), {})

    return CollectorEntry(label, build)


REGISTRY: dict[str, dict[str, CollectorEntry]] = {
    "spots": {
        "random_1": _random("Random (sigma 1)", 1.0),
        "random_5": _random("Random (sigma 5)", 5.0),
        "random_10": _random("Random (sigma 10)", 10.0),
        "random_20": _random("Random (sigma 20)", 20.0),
        "curiosity": _policy("curiosity", "Curiosity"),
        "uniform": _fixed("Uniform", C.collect_uniform, with_info=False),  # independent transitions
        "domain_curiosity": _policy("domain_curiosity", "Domain curiosity"),
    },
    "fetchslide": {
        "random": _random("Random"),
        "task": _policy("task", "Task policy"),
        "curiosity": _policy("curiosity", "Curiosity"),
        "domain_curiosity": _policy("domain_curiosity", "Domain curiosity"),
    },
    "findbox": {
        "random": _random("Random"),
        "random_reach": _fixed("Random reach", A.collect_random_reach),
        "curiosity": _policy("curiosity", "Curiosity"),
        "domain_curiosity": _policy("domain_curiosity", "Domain curiosity"),
        "box_reach": _fixed("Reach into box (reference, knows xi)", A.collect_box_reach),
    },
    # A user's scene (--env scene --scene FILE.toml) has no task or hand-made policy: random is the reference.
    "scene": {
        "random": _random("Random"),
        "curiosity": _policy("curiosity", "Curiosity"),
        "domain_curiosity": _policy("domain_curiosity", "Domain curiosity"),
    },
}


def register(env_name: str, name: str, entry: CollectorEntry) -> None:
    """Add a collector to ``env_name``'s evaluation (last in its tables)."""
    if name in REGISTRY.setdefault(env_name, {}):
        raise ValueError(f"collector {name!r} is already registered for {env_name}")
    REGISTRY[env_name][name] = entry


def names(env_name: str) -> list[str]:
    return list(REGISTRY[env_name])


def label(env_name: str, name: str) -> str:
    return REGISTRY[env_name][name].label


def policy_methods(env_name: str) -> tuple[str, ...]:
    """The learned collectors of ``env_name``, in training order."""
    used = {entry.policy for entry in REGISTRY[env_name].values()}
    return tuple(m for m in POLICY_METHODS if m in used)


def load_policies(paths, env_name: str) -> dict[str, TrainedRun]:
    """method -> restored ``TrainedRun`` of each ``experiments.run`` directory in ``paths``."""
    policies = {}
    for raw in paths:
        run = read_run(Path(raw), env_name, {}, policy_methods(env_name))
        policies[run.method] = load_policy(run, env_name, {})
    return policies


def rows(env_name: str) -> tuple[tuple[str, str], ...]:
    """(name, label) in table order."""
    return tuple((name, entry.label) for name, entry in REGISTRY[env_name].items())
