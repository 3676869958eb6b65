"""Where a findbox policy's domain-curiosity reward comes from: lambda * r_cur of its own
episodes, summed by the kind of step (box contact, table contact only, free motion) and by
sign, with each episode's total.

    python -m benchmarks.findbox_reward_split --runs RUN [RUN ...] [--episodes 64] [--seed 7]
                                              [--json OUT.json]

Each RUN is an ``experiments.run`` directory of findbox (its newest checkpoint or policy
export). Its policy and model play ``--episodes`` episodes (pairs of one xi, as in training)
with the training rollout (``domcur_jax.collect``); r_cur is the raw eps_pre - eps_post,
without the run's own floor (``r_cur_min``), so that runs with and without one compare.
What it showed is in docs/tuning.md#findbox.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks import common
from domcur_jax import compilation_cache
from domcur_jax.collect import make_collect
from experiments import cli
from experiments.configs import presets
from experiments.run_dir import load_policy, read_run

ENV = "findbox"


def split(r_cur: np.ndarray, box: np.ndarray, table: np.ndarray) -> dict:
    """Sums of ``r_cur`` (T, B) by step kind and sign, and the episodes' totals. ``box`` and
    ``table`` (T, B) flag steps with robot-box and robot-table contact."""
    kinds = {"box_contact": box, "table_contact_only": table & ~box, "free": ~box & ~table}
    out = {kind: {"positive": float(r_cur[m][r_cur[m] > 0].sum()), "negative": float(r_cur[m][r_cur[m] < 0].sum()),
                  "steps": int(m.sum())} for kind, m in kinds.items()}
    totals = r_cur.sum(axis=0)
    touched = box.any(axis=0)
    out["episodes"] = {
        "touching_box": int(touched.sum()), "total": int(totals.size),
        "touching_with_negative_total": int((touched & (totals < 0)).sum()),
        "totals_sorted": np.round(np.sort(totals), 1).tolist(),
    }
    return out


def rollout_split(run_path: Path, episodes: int, seed: int) -> dict:
    """``split`` of one run's episodes, with the run's r_cur floor and the lambda it used."""
    preset = presets.get(ENV, "cpu")
    run = load_policy(read_run(run_path, ENV, preset.env_overrides, ("domain_curiosity",)), ENV,
                      preset.env_overrides)
    env = envs.make(ENV, **preset.env_overrides)
    collect = jax.jit(make_collect(env, run.config, num_envs=episodes))
    k_xi, k_collect = jax.random.split(jax.random.PRNGKey(seed))
    xi = jnp.tile(jax.vmap(env.sample_domain)(jax.random.split(k_xi, episodes // 2)), (2, 1))
    r = collect(run.ts, k_collect, xi, None)
    r_cur = run.config.curiosity_lambda * np.asarray(r.eps_pre - r.eps_post)
    box = np.asarray(r.info["box_contact_force"]) > 0
    table = (np.asarray(r.info["contact_cost"]) - np.asarray(r.info["box_contact_force"])) > 0
    return {"run": str(run_path), "r_cur_min": run.config.r_cur_min, "lambda": run.config.curiosity_lambda,
            **split(r_cur, box, table)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.findbox_reward_split", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="+", type=Path, required=True)
    p.add_argument("--episodes", type=int, default=64, help="even: pairs of one xi")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--json")
    args = p.parse_args(argv)
    if args.episodes <= 0 or args.episodes % 2:
        p.error(f"--episodes must be a positive even number, got {args.episodes}")
    cli.prepare_backend(ENV)
    compilation_cache.enable()
    try:
        results = [rollout_split(path, args.episodes, args.seed) for path in args.runs]
    except cli.UsageError as error:
        p.error(str(error))
    for res in results:
        e = res["episodes"]
        print(f"{res['run']}: box contact +{res['box_contact']['positive']:.3g} {res['box_contact']['negative']:.3g}, "
              f"table +{res['table_contact_only']['positive']:.3g} {res['table_contact_only']['negative']:.3g}, "
              f"free +{res['free']['positive']:.3g} {res['free']['negative']:.3g}; {e['touching_box']}/{e['total']} "
              f"episodes touch the box, {e['touching_with_negative_total']} of them with a negative total")
    if args.json:
        Path(args.json).write_text(json.dumps({**common.metadata(), "runs": results}, indent=1))


if __name__ == "__main__":
    main()
