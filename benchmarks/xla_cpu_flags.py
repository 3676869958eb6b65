"""What XLA:CPU's fusion emitters cost MJX physics and give pure-JAX work, on this CPU.

    python -m benchmarks.xla_cpu_flags [--repeats 2] [--json OUT.json]

XLA flags hold for a whole process, so each setting (the default, and
``domcur_jax.xla_cpu.MJX_FLAGS``) runs in a child process of its own, alternately, ``--repeats``
times each. Every child times, after one compile-and-run call: a 100-step findbox rollout
(``lax.scan`` of ``env.step`` over 8 envs batched with ``lax.map``) with zero actions (the arm
holding still), with a joint PD hold, and with random actions; and the spots cpu preset's
train_step. The figures are the median seconds per call of each setting and their ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from benchmarks import common

WORKLOADS = ("findbox_zero_actions", "findbox_pd_hold", "findbox_random_actions", "spots_train_step")


def measure() -> dict[str, float]:
    """Seconds per call of each workload in this process (its XLA_FLAGS as they are)."""
    import jax
    import jax.numpy as jnp

    import envs
    from domcur_jax import compilation_cache
    from domcur_jax.evaluation import collectors
    from domcur_jax.train import make_train
    from experiments.configs import presets

    compilation_cache.enable()
    findbox = envs.make("findbox", episode_length=100, **presets.get("findbox", "cpu").env_overrides)
    xi = jnp.tile(jnp.array([[0.6, 0.0]]), (8, 1))
    hold = jnp.asarray(findbox.q_init)
    actors = {
        "findbox_zero_actions": lambda p, obs, t, k: 0.0 * obs[:7],
        "findbox_pd_hold": lambda p, obs, t, k: 16.0 * (hold - obs[:7]) - 8.0 * obs[7:],
        "findbox_random_actions": lambda p, obs, t, k: 2.5 * jax.random.normal(k, (7,)),
    }

    def timed(call) -> float:
        jax.block_until_ready(call(0))  # compile and run once
        started = time.perf_counter()
        jax.block_until_ready(call(1))
        return time.perf_counter() - started

    out = {}
    for name, act in actors.items():
        run = collectors.make_controller_collect(findbox, act, 8)
        out[name] = timed(lambda i, run=run: run(jax.random.PRNGKey(i), xi, jnp.zeros(8))[0])
    init_fn, train_step = make_train(envs.make("spots"), presets.get("spots", "cpu").train, donate_state=False)
    ts = init_fn(jax.random.PRNGKey(0))
    out["spots_train_step"] = timed(lambda i: train_step(ts)[1])
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m benchmarks.xla_cpu_flags", description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=2, help="child processes per setting (default 2)")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(measure()))
        return {}
    from domcur_jax import xla_cpu

    settings = {"default": "", "mjx_flags": " ".join(xla_cpu.MJX_FLAGS)}
    runs: dict[str, list[dict]] = {name: [] for name in settings}
    for _ in range(args.repeats):
        for name, flags in settings.items():
            env = {**os.environ, "XLA_FLAGS": flags}
            child = subprocess.run([sys.executable, "-m", "benchmarks.xla_cpu_flags", "--child"], env=env,
                                   capture_output=True, text=True, check=True, cwd=common.REPO)
            runs[name].append(json.loads(child.stdout.strip().splitlines()[-1]))
    median = {name: {w: statistics.median(r[w] for r in rs) for w in WORKLOADS} for name, rs in runs.items()}
    result = {
        **common.metadata(), "settings": settings, "repeats": args.repeats, "seconds_per_call": median,
        "default_over_mjx_flags": {w: median["default"][w] / median["mjx_flags"][w] for w in WORKLOADS},
        "runs": runs,
    }
    for w in WORKLOADS:
        print(f"{w:<24} default {median['default'][w]:8.3f} s  mjx flags {median['mjx_flags'][w]:8.3f} s  "
              f"ratio {result['default_over_mjx_flags'][w]:6.1f}")
    if args.json:
        common.write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
