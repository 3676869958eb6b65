"""Env-steps per second of (1) the environment alone, (2) the rollout with pre/post model
predictions and rewards, (3) the full train_step, at several num_envs.

    python benchmarks/steps_per_sec.py --env spots [--num-envs 64 256 1024] [--repeats 5]
                                       [--preset auto] [--parts env rollout train]
                                       [--batching auto] [--warmup-calls 3]
                                       [--overrides JSON] [--json OUT.json]

Each figure is the median over ``--repeats`` timed calls after one compile call and
``--warmup-calls`` untimed calls (default 3: on the 2-core CPU the first few calls of a
fresh process ran up to 1.6x slower than later ones, 2026-12-16); compile times are
reported separately. The train_step is timed in both of its phases, each from a fresh
state: ``train_step_warmup`` at iteration 0 (the model-only warm-up: no policy change,
``model_warmup_epochs`` model passes) and ``train_step`` after the warm-up and the clip
ramp (the PPO phase, ``model_epochs`` passes). All parts are measured in one process
so their ratios are comparable on a noisy machine. ``--parts env`` times only the
environment (random actions, the config's batching mode); ``--batching`` overrides the
preset's ``env_batching`` (e.g. to compare ``map`` and ``map_vmap`` on the CPU).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp

import envs
from domcur_jax import batching, compilation_cache
from domcur_jax.train import make_collect, make_train
from experiments.configs import presets


def _time(fn, arg, repeats, warmup_calls):
    t0 = time.perf_counter()
    out = fn(arg)
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t0
    for _ in range(warmup_calls):
        jax.block_until_ready(fn(arg))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(arg)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times)


def batching_mode(env, config) -> str:
    return batching.resolve(config.env_batching, env)


def env_only(env, config, num_envs):
    mode = batching_mode(env, config)
    reset = batching.batched(env.reset, mode, config.env_batching_chunk)
    step = batching.batched(env.step, mode, config.env_batching_chunk)

    @jax.jit
    def rollout(key):
        k_xi, k_reset, k_act = jax.random.split(key, 3)
        xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_envs))
        state = reset(jax.random.split(k_reset, num_envs), xi)

        def body(state, k):
            action = env.action_limit * 0.5 * jax.random.normal(k, (num_envs, env.action_size))
            state = step(state, action)
            return state, state.obs[:, 0]

        return jax.lax.scan(body, state, jax.random.split(k_act, env.episode_length))[1]

    return rollout


PARTS = ("env", "rollout", "train")


def measure(env_name: str, preset_name: str, sizes: list[int], repeats: int,
            parts: tuple[str, ...] = PARTS, batching: str | None = None, warmup_calls: int = 3,
            overrides: dict | None = None) -> dict:
    compilation_cache.enable()
    preset = presets.get(env_name, preset_name)
    base, _ = presets.with_overrides(preset, overrides or {})
    env = envs.make(env_name, **preset.env_overrides)
    rows = []
    for n in sizes:
        config = dataclasses.replace(base, num_envs=n, buffer_episodes=max(4 * n, base.buffer_episodes))
        if batching is not None:
            config = dataclasses.replace(config, env_batching=batching)
        steps = n * env.episode_length
        key = jax.random.PRNGKey(1)
        row: dict = {"num_envs": n, "env_batching": batching_mode(env, config), "compile_s": {}}
        timed = lambda fn, arg: _time(fn, arg, repeats, warmup_calls)  # noqa: E731
        if "env" in parts:
            row["compile_s"]["env_only"], t = timed(env_only(env, config, n), key)
            row["env_only_steps_per_s"] = steps / t
        if "rollout" in parts or "train" in parts:
            init_fn, train_step = make_train(env, config)
        if "rollout" in parts:
            ts = init_fn(jax.random.PRNGKey(0))
            collect = jax.jit(make_collect(env, config))
            row["compile_s"]["rollout"], t = timed(lambda k: collect(ts, k), key)
            row["rollout_with_model_steps_per_s"] = steps / t
        if "train" in parts:
            # train_step consumes its state: time successive iterations, from a fresh state
            # set to the first iteration of each phase (one compiled function serves both).
            phases = {"train_step_warmup": 0, "train_step": config.model_warmup + config.clip_ramp}
            for label, first_iteration in phases.items():
                ts = init_fn(jax.random.PRNGKey(0))
                state = {"ts": ts.replace(iteration=jnp.full_like(ts.iteration, first_iteration))}

                def advance(_):
                    state["ts"], metrics = train_step(state["ts"])
                    return metrics

                row["compile_s"][label], t = timed(advance, None)
                row[f"{label}_steps_per_s"] = steps / t
                row[f"{label}_seconds"] = t
        rows.append(row)
        figures = "  ".join(f"{k[:-len('_steps_per_s')]} {v:12.0f}" for k, v in row.items() if k.endswith("_steps_per_s"))
        print(f"num_envs={n:6d} [{row['env_batching']}]  {figures} env-steps/s  compile {row['compile_s']}", flush=True)
    device = jax.devices()[0]
    return {
        "env": env_name, "preset": preset.name, "episode_length": env.episode_length,
        "backend": jax.default_backend(), "device": getattr(device, "device_kind", str(device)),
        "jax_version": jax.__version__, "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"), "repeats": repeats, "warmup_calls": warmup_calls,
        "overrides": overrides or {},
        "command": " ".join(sys.argv), "rows": rows,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="spots", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=int, nargs="+", help="default: 64 256 1024 on CPU, 1024 4096 16384 otherwise")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--warmup-calls", type=int, default=3, help="untimed calls after the compile call")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="what to time (default: all)")
    p.add_argument("--batching", choices=batching.BATCHING_MODES, help="override the preset's env_batching")
    p.add_argument("--overrides", default="{}",
                   help='JSON of preset overrides, as benchmarks/seed_sweep.py takes, e.g. \'{"model_epochs": 8}\'')
    p.add_argument("--json", help="also write the result here")
    args = p.parse_args(argv)
    sizes = args.num_envs or ([64, 256, 1024] if jax.default_backend() == "cpu" else [1024, 4096, 16384])
    if args.repeats <= 0 or args.warmup_calls < 0 or any(n <= 0 for n in sizes):
        p.error("--repeats and --num-envs must be positive, --warmup-calls non-negative")
    try:
        overrides = json.loads(args.overrides)
        presets.with_overrides(presets.get(args.env, args.preset), overrides)
    except (ValueError, TypeError) as e:
        p.error(f"bad --overrides {args.overrides!r}: {e}")
    result = measure(args.env, args.preset, sizes, args.repeats, tuple(args.parts), args.batching,
                     args.warmup_calls, overrides)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
