"""How fast the BKF learns the spots from the data Algorithm 1 gives it before PPO starts.

    python -m benchmarks.spots_model_probe [--iterations 300] [--every 50] [--seed 0]
                                           [--overrides JSON] [--json OUT.json]

Runs the spots preset's train_step with the policy frozen at its initial Gaussian (a
model-only warm-up as long as ``--iterations``), so the model learns from random walks
only. Every ``--every`` iterations it scores the model on 256 scripted tours
(``collectors.spots_tour``: each spot entered once, then the honeypot; ``BKF.observe_episode``,
as the rollout scores a transition) and prints, per
spot, the mean r_cur = eps_pre - eps_post of the first in-spot transition next to its
eps_pre: the reward a policy would get for a spot, and how much of the surprise the
belief update explains (1.0 = all). The honeypot's mean r_cur should stay ~0.
``--overrides`` changes the preset as in ``benchmarks.seed_sweep`` (e.g.
``'{"model": {"causal_window": null}}'``). ``--json`` writes the probes with
``benchmarks.common.metadata()``. The quality of a model, not a speed figure.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

import envs
from benchmarks import common
from domcur_jax import compilation_cache
from domcur_jax.evaluation.collectors import spots_tour
from domcur_jax.config import make_model
from domcur_jax.train import make_train
from experiments.configs import presets

TOURS = 256


def first_entry_masks(env, obs: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Per spot, a (tours, T) mask of each tour's first transition into it; and the
    honeypot's mask."""
    region = np.asarray(jax.vmap(jax.vmap(env.region))(obs[:, 1:, :2]))
    firsts = []
    for spot in range(3):
        inside = region == spot
        mask = np.zeros_like(inside)
        entered = inside.any(axis=1)
        mask[np.flatnonzero(entered), inside.argmax(axis=1)[entered]] = True
        firsts.append(mask)
    return firsts, region == 3


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.spots_model_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=300, help="model-only train_step calls (default 300)")
    p.add_argument("--every", type=int, default=50, help="iterations between probes (default 50)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overrides", default="{}", help="JSON changes to the cpu preset (see benchmarks.seed_sweep)")
    p.add_argument("--json", help="write the probes here")
    args = p.parse_args(argv)
    if args.iterations <= 0 or args.every <= 0:
        p.error("--iterations and --every must be positive")
    try:
        config, _ = presets.with_overrides(presets.get("spots", "cpu"), json.loads(args.overrides))
    except (ValueError, TypeError) as e:
        p.error(f"bad --overrides: {e}")
    # The warm-up never ends, so the policy stays the initial one (clip 0, no PPO step).
    config = dataclasses.replace(config, model_warmup=args.iterations + 1)
    compilation_cache.enable()
    env = envs.make("spots")
    init_fn, train_step = make_train(env, config)
    model = make_model(env, config)

    keys = jax.random.split(jax.random.PRNGKey(10**4 + args.seed), TOURS + 1)
    xi = jax.vmap(env.sample_domain)(jax.random.split(keys[0], TOURS))
    obs, actions = jax.jit(jax.vmap(lambda k, x: spots_tour(env, k, x)))(keys[1:], xi)
    firsts, honeypot = first_entry_masks(env, np.asarray(obs))

    @jax.jit
    def tour_errors(model_params):
        """(eps_pre, eps_post) of every tour transition, (tours, T) each."""
        return jax.vmap(lambda o, a: model.observe_episode(model_params, o, a)[:2])(obs, actions)

    ts = init_fn(jax.random.PRNGKey(args.seed))
    probes, started = [], time.time()
    for it in range(1, args.iterations + 1):
        ts, metrics = train_step(ts)
        if it % args.every == 0 or it == args.iterations:
            pre, post = map(np.asarray, tour_errors(ts.model))
            r_cur = pre - post
            probe = {
                "iteration": it, "seconds": round(time.time() - started, 1),
                "model_loss": float(metrics["model_loss"]),
                "first_entry_r_cur": [float(r_cur[f].mean()) for f in firsts],
                "first_entry_eps_pre": [float(pre[f].mean()) for f in firsts],
                "honeypot_r_cur": float(r_cur[honeypot].mean()),
                "honeypot_eps_pre": float(pre[honeypot].mean()),
            }
            probes.append(probe)
            pairs = zip(probe["first_entry_r_cur"], probe["first_entry_eps_pre"])
            spots = "  ".join(f"{r:.3f}/{e:.2f}" for r, e in pairs)
            print(f"it {it:4d} ({probe['seconds']:.0f} s) model loss {probe['model_loss']:.3f} | first entry "
                  f"r_cur/eps_pre per spot {spots} | honeypot {probe['honeypot_r_cur']:.4f}/"
                  f"{probe['honeypot_eps_pre']:.2f}", flush=True)
    if args.json:
        common.write_json(args.json, {
            "overrides": json.loads(args.overrides), "config": repr(config), "seed": args.seed,
            **common.metadata(), "probes": probes,
        })


if __name__ == "__main__":
    main()
