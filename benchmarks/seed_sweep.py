"""Train several seeds of preset variants at once (``jax.vmap`` over seeds) and summarise
each seed's policy, to see how a result depends on the seed and on a setting.

    python -m benchmarks.seed_sweep --env spots --variants VARIANTS.json [--seeds 4]
                                    [--preset auto] [--time-budget 600] [--json OUT.jsonl]
                                    [--iterations N] [--deterministic] [--first-seed S]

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
``experiments.run --deterministic`` does, so that a grid repeats exactly.
"""
from __future__ import annotations

import argparse
import json
import time

import jax

import envs
from benchmarks import common
from domcur_jax import compilation_cache
from domcur_jax.collect import make_collect
from domcur_jax.train import make_train
from experiments import cli
from experiments.configs import presets
from experiments.train.seeds import batched, seed_keys, seed_slice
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
    compilation_cache.enable()
    env = envs.make(args.env, **preset.env_overrides)
    started = time.time()
    for name, config, iterations in built:
        if time.time() - started > args.time_budget:
            print(f"{name}: skipped (time budget spent)", flush=True)
            continue
        init, step = batched(*make_train(env, config))  # as `experiments.run --seeds`
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        keys = seed_keys(seeds)  # seed s: the key of `experiments.run --seed s`
        ts = init(keys)
        t0 = time.time()
        progress = []
        for it in range(iterations):
            ts, metrics = step(ts)
            if (it + 1) % 100 == 0 or it + 1 == iterations:
                progress.append({
                    "iteration": it + 1, "seconds": round(time.time() - t0, 1),
                    "r_cur": [float(x) for x in metrics["r_cur"]],
                    "model_loss": [float(x) for x in metrics["model_loss"]],
                })
                print(name, progress[-1], flush=True)
        train_seconds = time.time() - t0
        collect = jax.jit(jax.vmap(make_collect(env, config, args.eval_episodes)))
        rollouts = collect(ts, jax.vmap(lambda k: jax.random.fold_in(k, 10**6))(keys))
        summaries = [SUMMARIES[args.env](env, seed_slice(rollouts, s)) for s in range(args.seeds)]
        for seed, summary in zip(seeds, summaries):
            print(name, f"seed {seed}:", json.dumps(summary), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps({
                    "name": name, "config": repr(config), "iterations": iterations, "seeds": args.seeds,
                    "seed_list": list(seeds),
                    "train_seconds": train_seconds, "deterministic": args.deterministic, **common.metadata(),
                    "progress": progress, "summaries": summaries,
                }) + "\n")


if __name__ == "__main__":
    main()
