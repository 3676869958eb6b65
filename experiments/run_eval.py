"""How experiments.run evaluates a trained policy: the fixed key of a seed's evaluation, the
evaluation env and its collect. ``experiments.render`` replays exactly these episodes (same
xi draws, resets and action noise) through the same functions."""
from __future__ import annotations

from typing import Any, Callable

# Folded into the seed's key: evaluation episodes never share keys with training ones.
EVAL_KEY_FOLD = 10**6


def evaluation_key(seed: int):
    """The key of seed ``seed``'s evaluation episodes (summary.json's)."""
    import jax

    return jax.random.fold_in(jax.random.PRNGKey(seed), EVAL_KEY_FOLD)


def evaluation_env(env: Any, eval_steps: int | None) -> Any:
    """The env of the evaluation: the training env, with ``eval_steps`` steps if given."""
    return env.replace(episode_length=eval_steps) if eval_steps else env


def evaluation_collect(env: Any, config: Any, episodes: int, record: Callable | None = None,
                       out_shardings: Any = None) -> Callable:
    """jitted ``collect(ts, key) -> Rollout`` of ``episodes`` evaluation episodes of ``env``
    (the evaluation env); ``record`` as in ``domcur_jax.collect.make_collect``;
    ``out_shardings`` (e.g. replicated over a mesh) as in ``jax.jit``."""
    import jax

    from domcur_jax.collect import make_collect

    return jax.jit(make_collect(env, config, episodes, record=record), out_shardings=out_shardings)
