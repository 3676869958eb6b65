"""Env-only rollout speed of several env settings, A/B in one process with alternating calls
(so load that comes and goes on a shared machine hits every setting alike).

    python -m benchmarks.env_settings_ab --env findbox --num-envs 16 --rounds 7 \
        --variants '{"old": {"solver_iterations": 6, "ls_iterations": 8}, "new": {}}'

Each variant is a JSON object of env field overrides on top of the preset's (the first is
the baseline). Prints each variant's median seconds per rollout, env-steps/s and speed-up,
then the whole result as JSON with ``benchmarks.common.metadata()``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import jax

import envs
from benchmarks import common, steps_per_sec
from experiments.configs import presets


def compare(env_name: str, preset: str, num_envs: int, rounds: int, variants: dict[str, dict]) -> dict:
    """{variant: {"seconds", "steps_per_s", "speed_up", "calls"}}; the first variant is the base."""
    rollouts = {}
    for name, overrides in variants.items():
        _, base, env = steps_per_sec.setup(env_name, preset, env_overrides=overrides)
        fn = steps_per_sec.env_only(env, steps_per_sec.sized(base, num_envs), num_envs)
        jax.block_until_ready(fn(jax.random.PRNGKey(1)))  # compile
        rollouts[name] = (fn, num_envs * env.episode_length)
    calls: dict[str, list[float]] = {name: [] for name in rollouts}
    for r in range(rounds):
        for name, (fn, _) in rollouts.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(jax.random.PRNGKey(2 + r)))
            calls[name].append(time.perf_counter() - t0)
    base_s = statistics.median(next(iter(calls.values())))
    return {
        name: {"seconds": statistics.median(ts), "steps_per_s": rollouts[name][1] / statistics.median(ts),
               "speed_up": base_s / statistics.median(ts), "calls": ts}
        for name, ts in calls.items()
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.env_settings_ab", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="findbox", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--variants", required=True, help="JSON object {name: {env field: value}}")
    args = p.parse_args(argv)
    variants = steps_per_sec.json_arg(p, "--variants", args.variants)
    if not variants or not all(isinstance(v, dict) for v in variants.values()):
        p.error("--variants must map names to JSON objects of env overrides")
    result = compare(args.env, args.preset, args.num_envs, args.rounds, variants)
    for name, r in result.items():
        print(f"{name:12s} {r['seconds']:.3f} s/call  {r['steps_per_s']:10.0f} env-steps/s  x{r['speed_up']:.2f}")
    print(json.dumps({"env": args.env, "num_envs": args.num_envs, **common.metadata(),
                      "variants": variants, "result": result}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
