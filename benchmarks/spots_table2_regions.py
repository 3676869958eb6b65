"""Where spots' Table II error comes from, under the old and the paper's protocol, per region.

    python -m benchmarks.spots_table2_regions --runs DC_RUN [CURIOSITY_RUN] [--collectors NAME ...]
        [--episodes 4800] [--seed 0] [--steps 1000] [--lstm-size 64] [--post-hidden 256 256 256]
        [--no-own] [--out DIR]

Per collector (one seed; the evaluation's split, sequence length and settings):

- **own context** (the protocol before the paper's Table II was followed): the LSTM next-state model
  (``sequence_models.train_next_state``) trained on the collector's train split, then run on the
  Uniform held-out episodes, whose own transitions are its context;
- **collector context** (the paper's, ``spots_table2``): adapt on the collector's held-out
  episode, predict Uniform transitions of the same domain; its model has the evaluation's sizes
  unless ``--lstm-size`` / ``--post-hidden`` say otherwise, and its record has the error curve
  over context lengths and the Bayes floor of the same targets (``floor_*``). ``--no-own``
  skips the own-context model.

For both, the squared error of the predicted s' in env units (summed over x, y, alpha) of each
Uniform test transition is split by ``spots_reference.REGIONS``. The own-context model's
transitions are those at context lengths 25..T-1 of every held-out Uniform episode (the
prediction after exactly 50 is also given: the old Table II value, here in env units).
Writes ``regions.json`` and ``regions.png`` (stacked bars: each region's contribution).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import envs
from benchmarks import common
from domcur_jax import compilation_cache
from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation import sequence_models as sm
from domcur_jax.evaluation import spots_table2
from domcur_jax.evaluation.dataset import transition_arrays
from domcur_jax.evaluation.spots_reference import errors_by_region, transition_regions
from experiments import collectors as registry
from experiments import plots
from experiments.evaluate.seed import collector_key, split_episodes
from experiments.evaluate.settings import default_settings

OWN_CONTEXT_FROM = 25  # the own-context model's test transitions start after this many observed


def own_context_errors(env, model, uniform_held) -> tuple[np.ndarray, np.ndarray, float]:
    """(squared errors (N, T - from), regions (N, T - from), error after exactly 50) in env units."""
    s, a, s_next = (np.asarray(x) for x in transition_arrays(uniform_held))
    squared = ((sm.predict_next_state(model, uniform_held) - s_next) ** 2).sum(axis=-1)  # (N, T)
    regions = transition_regions(env, s, a, s_next)
    return squared[:, OWN_CONTEXT_FROM:], regions[:, OWN_CONTEXT_FROM:], float(squared[:, 50].mean())


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="*", default=[], help="experiments.run directories (domain_curiosity, curiosity)")
    p.add_argument("--collectors", nargs="+", default=["random_10", "uniform", "domain_curiosity"])
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="budget of both models (default: the cpu preset's)")
    p.add_argument("--lstm-size", type=int, default=None, help="the context model's LSTM (default: the preset's)")
    p.add_argument("--post-hidden", type=int, nargs="+", default=None,
                   help="the context model's prediction MLP widths (default: the preset's)")
    p.add_argument("--no-own", action="store_true", help="skip the own-context model")
    p.add_argument("--out", default="/tmp/spots_table2_regions")
    args = p.parse_args(argv)
    compilation_cache.enable()
    t0 = time.time()
    settings = default_settings("spots", "cpu")
    episodes = args.episodes or settings.episodes
    env = envs.make("spots", episode_length=settings.episode_length)
    policies = registry.load_policies(args.runs, "spots")
    sources = registry.Sources(policies=policies, random_action_std=1.0)
    names = [n for n in registry.names("spots") if n in args.collectors]
    if not args.no_own and "uniform" not in names:
        print("error: the own-context model is tested on Uniform's held-out episodes: "
              "add uniform to --collectors or pass --no-own", file=sys.stderr)
        raise SystemExit(2)
    seed = args.seed
    splits = {}
    for i, name in enumerate(registry.names("spots")):  # the evaluation's keys, whatever the subset
        if name in names:
            data, _ = registry.REGISTRY["spots"][name].build(sources)(env, episodes, collector_key(seed, i))
            splits[name] = split_episodes(seed, i, data, settings.sequence_steps)
    steps = args.steps or settings.next_state_steps
    common_args = dict(batch_size=settings.batch_size, seed=seed, learning_rate=settings.next_state_lr,
                       steps=steps, eval_every=settings.eval_every, patience=settings.next_state_patience,
                       min_rel_improvement=settings.min_rel_improvement, lr_decays=settings.lr_decays,
                       lr_decay_factor=settings.lr_decay_factor)
    sizes = {**settings.next_state_sizes(), **({"lstm_size": args.lstm_size} if args.lstm_size else {}),
             **({"post_hidden": tuple(args.post_hidden)} if args.post_hidden else {})}
    uniform_held = None if args.no_own else splits["uniform"][1]
    result = {"collectors": names, "episodes": episodes, "seed": seed, "steps": steps, "sizes": sizes,
              "own": {}, "collector": {}}
    for name in names:
        train, held = splits[name]
        if not args.no_own:
            own = sm.train_next_state(train, sm.NextStateConfig(**common_args))
            squared, regions, after50 = own_context_errors(env, own, uniform_held)
            result["own"][name] = {"error_after_50": after50, "error_from_25": float(squared.mean()),
                                   "by_region": errors_by_region(squared, regions),
                                   "best_step": own.validation.best_step, "updates_run": own.validation.updates_run}
            print(f"{name}: own context {after50:.3f} (25..T: {squared.mean():.3f})", flush=True)
        t_model = time.time()
        record = spots_table2.evaluate_collector(env, train, held, cp.ContextPredictionConfig(**common_args, **sizes),
                                                 seed)
        result["collector"][name] = {
            "error_after_50": record["error_after"], "by_region": record["error_by_region"],
            "by_dim": record["error_by_dim"], "best_step": record["best_step"], "updates_run": record["updates_run"],
            "curve_lengths": record["curve_lengths"], "error_vs_n": record["error_vs_n"],
            "floor_after_50": record["floor_after"], "floor_vs_n": record["floor_vs_n"],
            "floor_by_region": record["floor_by_region"], "seconds": round(time.time() - t_model, 1)}
        print(f"{name}: collector context {record['error_after']:.3f} (with none {record['error_vs_n'][0]:.3f}), "
              f"Bayes floor {record['floor_after']:.3f}", flush=True)
    result.update(common.metadata(), seconds=round(time.time() - t0, 1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "regions.json").write_text(json.dumps(result, indent=1))
    labels = {n: registry.label("spots", n) for n in names}
    for which, title in (("own", "own context: trained on the collector, adapts on Uniform"),
                         ("collector", "collector context: adapts on the collector's episode")):
        if not result[which]:
            continue
        plots.region_errors({labels[n]: {r: v["contribution"] for r, v in result[which][n]["by_region"].items()}
                             for n in names}, out / f"regions_{which}.png",
                            title=f"Uniform test transitions, {title}",
                            ylabel="contribution to the mean squared error of s' (env units)")
    print(f"wrote {out} in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
