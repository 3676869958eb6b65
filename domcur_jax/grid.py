"""Several settings and seeds in one vmapped train_step.

``make_grid_train(env, configs)`` takes configs that differ only in ``TRACED_FIELDS``
(learning rates, coefficients, the warm-up length: numbers the jitted step uses in
arithmetic, never in Python control flow or array shapes). Those fields become traced
per-run values, so a single compiled program trains every (config, seed) run side by side,
with one leading run axis on the state, as ``jax.vmap`` over seeds does for one config.
Every other field must be the same in all configs: it sets shapes or the program itself.
"""
from __future__ import annotations

import copy
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax.config import TrainConfig, dotted_fields
from domcur_jax.sharding import Layout
from domcur_jax.train import TrainState, buffer_capacity, init_state, make_trainer, train_step

# Dotted TrainConfig fields a grid may vary, each used only as a number inside the jitted step.
TRACED_FIELDS = ("ppo.learning_rate", "ppo.entropy_coef", "ppo.init_std", "curiosity_lambda", "model_warmup")


def varied_fields(configs: Sequence[TrainConfig]) -> tuple[str, ...]:
    """The dotted fields in which ``configs`` differ, in TRACED_FIELDS order; ValueError
    naming every differing field that a grid cannot vary."""
    if not configs:
        raise ValueError("a grid needs at least one config")
    first = dotted_fields(configs[0])
    differing = {name for c in configs[1:] for name, value in dotted_fields(c).items() if value != first[name]}
    if fixed := sorted(differing - set(TRACED_FIELDS)):
        raise ValueError(f"configs of one grid may differ only in {', '.join(TRACED_FIELDS)}; "
                         f"they differ in {', '.join(fixed)}")
    return tuple(f for f in TRACED_FIELDS if f in differing)


def with_values(config: TrainConfig, fields: Sequence[str], values: Sequence[Any]) -> TrainConfig:
    """``config`` with each dotted field set to its value (a tracer inside the grid's step).
    The dataclasses' own checks are skipped: the concrete configs passed them already, and a
    tracer cannot be compared in Python."""
    for dotted, value in zip(fields, values):
        config = _set(config, dotted, value)
    return config


def _set(config: Any, dotted: str, value: Any) -> Any:
    name, _, rest = dotted.partition(".")
    changed = copy.copy(config)  # a frozen dataclass, copied without __init__'s checks
    object.__setattr__(changed, name, _set(getattr(config, name), rest, value) if rest else value)
    return changed


def grid_values(configs: Sequence[TrainConfig], fields: Sequence[str], seeds_per_config: int) -> tuple[jax.Array, ...]:
    """Each varied field's value for every run, config-major (config i's seeds are runs
    i * seeds_per_config ...), with the field's own type (int or float)."""
    values = []
    for dotted in fields:
        column = np.repeat([dotted_fields(c)[dotted] for c in configs], seeds_per_config)
        dtype = jnp.int32 if isinstance(dotted_fields(configs[0])[dotted], int) else jnp.float32
        values.append(jnp.asarray(column, dtype))
    return tuple(values)


def make_grid_train(
    env: Any, configs: Sequence[TrainConfig], buffer_episodes: int | None = None,
) -> tuple[tuple[str, ...], Callable[[jax.Array, tuple], TrainState], Callable[[TrainState, tuple], tuple[TrainState, dict]]]:
    """``(fields, init(keys, values), step(ts, values))`` for a grid of ``configs``: ``fields``
    the varied ones (``varied_fields``); ``keys`` (runs, 2) and ``values`` (``grid_values``,
    one (runs,) array per field) carry a leading run axis, as does the state. Run r trains
    the config its values give from its key, as ``make_train(env, that config)`` would, up to
    float rounding. ``step`` donates its input state."""
    fields = varied_fields(configs)
    base = configs[0]
    capacity = buffer_episodes if buffer_episodes is not None else buffer_capacity(env, base)[0]

    def trainer(values):
        return make_trainer(env, with_values(base, fields, values), capacity, Layout())

    def init_one(key, values):
        return init_state(trainer(values), key)

    def step_one(ts, values):
        return train_step(trainer(values), ts)

    return fields, jax.jit(jax.vmap(init_one)), jax.jit(jax.vmap(step_one), donate_argnums=0)
