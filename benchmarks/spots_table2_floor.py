"""Table II's floor on spots over several seeds: what each collector's context is worth to the
best possible next-state model, without training one.

    python -m benchmarks.spots_table2_floor --runs DC_RUN CURIOSITY_RUN [--seeds 4] [--episodes N]
        [--out benchmarks/results/spots_table2_floor.json]

Per seed and collector, the evaluation's own data (``experiments.evaluate.seed``: the same keys,
split and sequence length, the cpu preset's episode count unless ``--episodes``) and the Uniform
test targets of its Table II (``spots_table2.test_targets``) are scored with the Bayes-optimal
predictor (``domcur_jax.evaluation.bayes_next_state``):

- ``floor``: the predictor that reads the context and the target's state, as Table II's model
  does: the least error any such model could reach;
- ``context_floor``: one blind to the target's own alpha, so only the context informs xi.

Both after 50 context transitions and with none (n = 0), and each region's contribution. The
JSON has mean, std (ddof=1) and the per-seed values; a Markdown table is printed.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import envs
from benchmarks import common
from domcur_jax import compilation_cache
from domcur_jax.evaluation import spots_table2
from experiments import collectors as registry
from experiments.evaluate.seed import collector_key, split_episodes
from experiments.evaluate.settings import PREDICTION_AFTER, default_settings
from experiments.evaluate.tables import spread

FLOORS = {"floor": True, "context_floor": False}  # prefix -> the predictor reads the target's alpha


def seed_records(env, sources, names: list[str], seed: int, episodes: int, sequence_steps: int) -> dict:
    """collector -> both floors' records at one seed (the evaluation's data and targets)."""
    out = {}
    for i, name in enumerate(registry.names("spots")):  # the evaluation's keys, whatever the subset
        if name not in names:
            continue
        data, _ = registry.REGISTRY["spots"][name].build(sources)(env, episodes, collector_key(seed, i))
        _, held = split_episodes(seed, i, data, sequence_steps)
        targets = spots_table2.test_targets(env, held, seed)
        out[name] = {}
        for prefix, use_target_state in FLOORS.items():
            out[name].update(spots_table2.bayes_floor(env, held, targets, use_target_state=use_target_state,
                                                      prefix=f"{prefix}_"))
    return out


def summarise(per_seed: list[dict], names: list[str]) -> dict:
    """Per collector and floor: mean/std/seeds after 50 and at n = 0, and the mean contribution per region."""
    out = {}
    for name in names:
        records = [r[name] for r in per_seed]
        row = {}
        for prefix in FLOORS:
            after = [r[f"{prefix}_after"] for r in records]
            none = [r[f"{prefix}_vs_n"][0] for r in records]
            row[prefix] = {"mean": spread(after)[0], "std": spread(after)[1], "seeds": after,
                           "no_context": {"mean": spread(none)[0], "std": spread(none)[1], "seeds": none},
                           "by_region": {region: float(np.mean([r[f"{prefix}_by_region"][region]["contribution"]
                                                                for r in records]))
                                         for region in records[0][f"{prefix}_by_region"]}}
        out[name] = row
    return out


def markdown(summary: dict, labels: dict) -> str:
    seeds = len(next(iter(summary.values()))["floor"]["seeds"])
    lines = [f"| collector | floor after {PREDICTION_AFTER} | floor, no context | context-only floor after "
             f"{PREDICTION_AFTER} | context-only, no context |", "|---|---:|---:|---:|---:|"]
    fmt = lambda r: f"{r['mean']:.4f} ± {r['std']:.4f}"  # noqa: E731
    for name, row in summary.items():
        f, c = row["floor"], row["context_floor"]
        lines.append(f"| {labels[name]} | {fmt(f)} | {fmt(f['no_context'])} | {fmt(c)} | {fmt(c['no_context'])} |")
    return "\n".join(lines + ["", f"mean ± std over {seeds} seed(s)"])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="*", default=[], help="experiments.run directories (domain_curiosity, curiosity)")
    p.add_argument("--collectors", nargs="+", default=None, help="default: every spots collector")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--episodes", type=int, default=None, help="per collector and seed (default: the cpu preset's)")
    p.add_argument("--out", default=str(common.RESULTS / "spots_table2_floor.json"))
    args = p.parse_args(argv)
    compilation_cache.enable()
    t0 = time.time()
    settings = default_settings("spots", "cpu")
    episodes = args.episodes or settings.episodes
    env = envs.make("spots", episode_length=settings.episode_length)
    policies = registry.load_policies(args.runs, "spots")
    names = [n for n in registry.names("spots") if args.collectors is None or n in args.collectors]
    missing = [n for n in names if registry.REGISTRY["spots"][n].policy not in (None, *policies)]
    if missing:
        print(f"error: collectors {missing} need their policy's run directory in --runs", file=sys.stderr)
        raise SystemExit(2)
    sources = registry.Sources(policies=policies, random_action_std=1.0)
    per_seed = []
    for seed in range(args.seeds):
        per_seed.append(seed_records(env, sources, names, seed, episodes, settings.sequence_steps))
        print(f"seed {seed}: " + ", ".join(f"{n} {per_seed[-1][n]['floor_after']:.4f}" for n in names), flush=True)
    labels = {n: registry.label("spots", n) for n in names}
    summary = summarise(per_seed, names)
    result = {**common.metadata(), "episodes": episodes, "seeds": args.seeds, "after": PREDICTION_AFTER,
              "labels": labels, "collectors": summary, "seconds": round(time.time() - t0, 1)}
    common.write_json(args.out, result)
    print(markdown(summary, labels))
    print(f"wrote {args.out} in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
