"""Train several seeds of preset variants at once (``jax.vmap`` over seeds) and summarise
each seed's policy, to see how a result depends on the seed and on a setting.

    python -m benchmarks.seed_sweep --env spots --variants VARIANTS.json [--seeds 4]
                                    [--preset auto] [--time-budget 600] [--json OUT.jsonl]
                                    [--iterations N] [--deterministic] [--first-seed S]
                                    [--together]

VARIANTS.json is a list of ``[name, overrides]``: ``overrides`` replaces TrainConfig
fields of the preset, with nested ``"model"`` / ``"ppo"`` dicts for ModelConfig /
PPOConfig fields and ``"iterations"`` for the run length, e.g.
``[["base", {}], ["more model passes", {"model_epochs": 16}]]``. Every seed of a
variant trains in one vmapped train_step, as ``experiments.run --seeds`` does (cheap on a
GPU, where one seed leaves the card mostly idle; seed s starts from the same key as
``experiments.run --seed s``, though batched float arithmetic can make its run differ),
then 100 fresh episodes per seed are summarised as ``experiments.run`` does. A variant
starts only while ``--time-budget`` seconds have not passed; each finished variant is
appended to ``--json`` as one line (with ``benchmarks.common.metadata()``), so a cut run
keeps what it did. ``--iterations`` sets every variant's run length (a quick check of a
grid); ``--deterministic`` turns on XLA:GPU's deterministic operations, as
``experiments.run --deterministic`` does, so that a grid repeats exactly. ``--together``
trains every variant x seed in one vmapped train_step (``domcur_jax.grid``: the variants
may differ only in the settings it can trace, such as learning rates and the warm-up): one
compile for the whole grid. How its time compares with one variant's on a GPU is not yet measured.
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

import envs
from benchmarks import common
from domcur_jax import compilation_cache
from domcur_jax.collect import make_collect
from domcur_jax.grid import grid_values, make_grid_train, varied_fields
from experiments import cli
from experiments.configs import presets
from experiments.train.seeds import seed_keys, seed_slice
from experiments.summaries import SUMMARIES


def main(argv: list[str] | None = None) -> None:
    """Parse arguments, train every variant that fits the time budget, print and append."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.seed_sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", required=True, choices=sorted(SUMMARIES))
    p.add_argument("--variants", required=True, help="JSON file: list of [name, overrides]")
    p.add_argument("--seeds", type=int, default=4, help="seeds per variant, trained under one vmap")
    p.add_argument("--first-seed", type=int, default=0, help="the seeds are first-seed, first-seed + 1, ...")
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--time-budget", type=float, default=600.0,
                   help="seconds after which no new variant is started")
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--json", help="append one JSON line per finished variant here")
    p.add_argument("--iterations", type=int, help="every variant's run length (default: each variant's own)")
    p.add_argument("--deterministic", action="store_true", help="XLA:GPU's deterministic operations")
    p.add_argument("--together", action="store_true",
                   help="every variant x seed in one vmapped train_step (variants may differ only in "
                        "domcur_jax.grid.TRACED_FIELDS, and must share their iterations)")
    args = p.parse_args(argv)
    if args.first_seed < 0:
        p.error("--first-seed must be >= 0")
    if args.seeds <= 0 or args.eval_episodes <= 0 or (args.iterations is not None and args.iterations <= 0):
        p.error("--seeds, --eval-episodes and --iterations must be positive")
    try:
        cli.prepare_backend(args.env, deterministic=args.deterministic)
    except cli.UsageError as e:
        p.error(str(e))
    try:
        with open(args.variants) as f:
            variants = json.load(f)
        preset = presets.get(args.env, args.preset)
        built = [(name, *presets.with_overrides(preset, overrides)) for name, overrides in variants]
        if args.iterations is not None:
            built = [(name, config, args.iterations) for name, config, _ in built]
    except (OSError, ValueError, TypeError) as e:
        p.error(f"bad --variants file {args.variants!r}: {e}")
    if args.together:
        if len({iterations for _, _, iterations in built}) > 1:
            p.error("--together: every variant must train the same number of iterations")
        try:
            varied_fields([config for _, config, _ in built])
        except ValueError as e:
            p.error(f"--together: {e}")
    compilation_cache.enable()
    env = envs.make(args.env, **preset.env_overrides)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    groups = [built] if args.together else [[variant] for variant in built]
    started = time.time()
    for group in groups:
        if time.time() - started > args.time_budget:
            print(f"{', '.join(name for name, _, _ in group)}: skipped (time budget spent)", flush=True)
            continue
        sweep(env, args, group, seeds)


def sweep(env, args, group: list, seeds: range) -> None:
    """Train ``group``'s variants x ``seeds`` in one vmapped train_step, then summarise and
    append each variant as one JSON line."""
    configs = [config for _, config, _ in group]
    iterations = group[0][2]
    fields, init, step = make_grid_train(env, configs)
    values = grid_values(configs, fields, len(seeds))
    keys = jnp.tile(seed_keys(seeds), (len(group), 1))  # seed s: the key of `experiments.run --seed s`
    ts = init(keys, values)
    t0 = time.time()
    progress = []
    for it in range(iterations):
        ts, metrics = step(ts, values)
        if (it + 1) % 100 == 0 or it + 1 == iterations:
            progress.append({
                "iteration": it + 1, "seconds": round(time.time() - t0, 1),
                "r_cur": [float(x) for x in metrics["r_cur"]],
                "model_loss": [float(x) for x in metrics["model_loss"]],
            })
            print(", ".join(name for name, _, _ in group), progress[-1], flush=True)
    train_seconds = time.time() - t0
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 10**6))(seed_keys(seeds))
    for v, (name, config, _) in enumerate(group):
        runs = slice(v * len(seeds), (v + 1) * len(seeds))
        collect = jax.jit(jax.vmap(make_collect(env, config, args.eval_episodes)))
        rollouts = collect(jax.tree.map(lambda x: x[runs], ts), eval_keys)
        summaries = [SUMMARIES[args.env](env, seed_slice(rollouts, s)) for s in range(len(seeds))]
        for seed, summary in zip(seeds, summaries):
            print(name, f"seed {seed}:", json.dumps(summary), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps({
                    "name": name, "config": repr(config), "iterations": iterations, "seeds": args.seeds,
                    "seed_list": list(seeds), "together": [n for n, _, _ in group] if len(group) > 1 else None,
                    "train_seconds": train_seconds, "deterministic": args.deterministic, **common.metadata(),
                    "progress": [{**entry, "r_cur": entry["r_cur"][runs], "model_loss": entry["model_loss"][runs]}
                                 for entry in progress],
                    "summaries": summaries,
                }) + "\n")


if __name__ == "__main__":
    main()
