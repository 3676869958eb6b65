"""A trained run's summary: its policy on fresh evaluation episodes beside the random
collector on the same xi draws, written as summary.json, a figure of the episodes and the
learning curves; for several seeds, their aggregate.

The evaluation episodes are fixed by the seed (``evaluation_key``), the evaluation env and
its collect; ``experiments.render`` replays exactly these episodes (same xi draws, resets
and action noise) through the same functions.
"""
from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax import rewards
from domcur_jax.collect import make_collect
from domcur_jax.distributed import is_primary
from experiments import plots
from experiments.summaries import SUMMARIES
from experiments.train.files import RunFiles, keep_earlier_results, read_metrics
from experiments.train.plan import RunPlan

if TYPE_CHECKING:
    from domcur_jax.collect import Rollout
    from domcur_jax.config import TrainConfig
    from domcur_jax.train import TrainState
    from envs.base import Env

# Folded into the seed's key: evaluation episodes never share keys with training ones.
EVAL_KEY_FOLD = 10**6
FIGURE_EPISODES = 5  # evaluation episodes drawn in the run's figure
# The one figure per env that says whether the exploration worked (aggregated over seeds).
KEY_FIGURES = {"spots": "all_spots_fraction", "findbox": "box_touched_fraction",
               "fetchslide": "puck_moved_fraction"}


def evaluation_key(seed: int):
    """The key of seed ``seed``'s evaluation episodes (summary.json's)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), EVAL_KEY_FOLD)


def evaluation_env(env: Env, eval_steps: int | None) -> Env:
    """The env of the evaluation: the training env, with ``eval_steps`` steps if given."""
    return env.replace(episode_length=eval_steps) if eval_steps else env


def evaluation_collect(env: Env, config: TrainConfig, episodes: int, record: Callable | None = None,
                       out_shardings: Any = None) -> Callable[[TrainState, Any], Rollout]:
    """jitted ``collect(ts, key) -> Rollout`` of ``episodes`` evaluation episodes of ``env``
    (the evaluation env); ``record`` as in ``domcur_jax.collect.make_collect``;
    ``out_shardings`` (e.g. replicated over a mesh) as in ``jax.jit``."""
    return jax.jit(make_collect(env, config, episodes, record=record), out_shardings=out_shardings)


def warmup_warning(plan: RunPlan) -> str | None:
    """Says so when the policy never left the model-only warm-up (it is the initial one)."""
    warmup = plan.train_config.model_warmup
    if plan.iterations > warmup or plan.train_config.method == "random":
        return None
    return (f"the policy never left the model-only warm-up ({plan.iterations} iterations <= model_warmup "
            f"{warmup}): the evaluation shows the untrained initial policy")


def summarise(plan: RunPlan, env: Env, collect: Callable, ts: TrainState, files: RunFiles, train_seconds: float,
              random_collect: Callable) -> dict:
    """Evaluate one run's policy on fresh episodes, beside the random collector on the same
    xi draws; writes summary.json, the figure and the learning curves."""
    eval_key = evaluation_key(plan.seed)
    rollout = collect(ts, eval_key)
    c = plan.train_config
    terms = rewards.method(plan.method).reward_terms(
        rollout.eps_pre, rollout.eps_post, rollout.task_reward, rollout.control_cost, rollout.contact_cost,
        c.reward_weights)
    summary: dict[str, Any] = {
        "env": plan.env_name, "method": plan.method, "preset": plan.preset_name,
        "preset_description": plan.description,
        "seed": plan.seed, "iterations": plan.iterations, "train_seconds": round(train_seconds, 1),
        "eval_episodes": plan.eval_episodes,
        "nonfinite_episodes": int(ts.nonfinite_episodes),
        "final_metrics": files.metrics,
        "eval_mean_r_cur_per_step": float(np.mean(np.asarray(rollout.eps_pre - rollout.eps_post))),
        # xi of the episodes the figure draws (experiments.render replays the same ones)
        f"eval_xi_first{FIGURE_EPISODES}": np.asarray(rollout.xi[:FIGURE_EPISODES]).tolist(),
    }
    warning = warmup_warning(plan)
    if warning:
        summary["warning"] = warning
    summary.update(SUMMARIES[plan.env_name](env, rollout))
    summary["eval_cost_shares"] = {k: float(v) for k, v in terms.cost_shares(jnp.ones_like(terms.signal)).items()}
    if plan.method != "random" and plan.env_name in KEY_FIGURES:
        key_figure = KEY_FIGURES[plan.env_name]
        baseline = SUMMARIES[plan.env_name](env, random_collect(ts, eval_key))
        summary[f"random_policy_{key_figure}"] = baseline[key_figure]
    if is_primary():
        figure_name, draw = plots.RUN_FIGURES[plan.env_name]
        keep_earlier_results(plan.out, [figure_name, plots.LEARNING_CURVES, "summary.json"])
        draw(env, rollout, plan.out / figure_name, count=FIGURE_EPISODES,
             title=f"{plan.env_name}: {plan.method} ({FIGURE_EPISODES} evaluation episodes)")
        plots.learning_curves(read_metrics(plan.out / "metrics.jsonl"), plan.out / plots.LEARNING_CURVES,
                              title=f"{plan.env_name}: {plan.method}, seed {plan.seed}")
        (plan.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def seeds_summary(env_name: str, summaries: list[dict]) -> dict:
    """The aggregate of several seeds' summaries: the env's key figure per seed, mean, min."""
    key = KEY_FIGURES[env_name]
    values = {str(s["seed"]): s[key] for s in summaries}
    first = summaries[0]
    aggregate = {
        "env": env_name, "method": first["method"], "preset": first["preset"], "iterations": first["iterations"],
        "seeds": [s["seed"] for s in summaries], "runs": [f"seed{s['seed']}" for s in summaries],
        "key_figure": key, "per_seed": values,
        "mean": sum(values.values()) / len(values), "min": min(values.values()),
        "train_seconds": max(s["train_seconds"] for s in summaries),
    }
    if "warning" in first:
        aggregate["warning"] = first["warning"]
    return aggregate
