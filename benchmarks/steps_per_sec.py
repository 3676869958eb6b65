"""Env-steps per second of (1) the environment alone, (2) the rollout with pre/post model
predictions and rewards, (3) the full train_step, at several num_envs.

    python benchmarks/steps_per_sec.py --env spots [--num-envs 64 256 1024] [--repeats 5]
                                       [--preset auto] [--parts env rollout train]
                                       [--batching auto] [--json OUT.json]

Each figure is the median over ``--repeats`` timed calls after one warm-up (compile)
call; compile times are reported separately. All parts are measured in one process so
their ratios are comparable on a noisy machine. ``--parts env`` times only the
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

import envs
from domcur_jax import batching, compilation_cache
from domcur_jax.train import make_collect, make_train
from experiments.configs import presets


def _time(fn, arg, repeats):
    t0 = time.perf_counter()
    out = fn(arg)
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t0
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
            parts: tuple[str, ...] = PARTS, batching: str | None = None) -> dict:
    compilation_cache.enable()
    preset = presets.get(env_name, preset_name)
    env = envs.make(env_name, **preset.env_overrides)
    rows = []
    for n in sizes:
        config = dataclasses.replace(preset.train, num_envs=n, buffer_episodes=max(4 * n, preset.train.buffer_episodes))
        if batching is not None:
            config = dataclasses.replace(config, env_batching=batching)
        steps = n * env.episode_length
        key = jax.random.PRNGKey(1)
        row: dict = {"num_envs": n, "env_batching": batching_mode(env, config), "compile_s": {}}
        if "env" in parts:
            row["compile_s"]["env_only"], t = _time(env_only(env, config, n), key, repeats)
            row["env_only_steps_per_s"] = steps / t
        if "rollout" in parts or "train" in parts:
            init_fn, train_step = make_train(env, config)
            ts = init_fn(jax.random.PRNGKey(0))
        if "rollout" in parts:
            collect = jax.jit(make_collect(env, config))
            row["compile_s"]["rollout"], t = _time(lambda k: collect(ts, k), key, repeats)
            row["rollout_with_model_steps_per_s"] = steps / t
        if "train" in parts:
            # train_step consumes its state: time successive iterations.
            state = {"ts": ts}

            def advance(_):
                state["ts"], metrics = train_step(state["ts"])
                return metrics

            row["compile_s"]["train_step"], t = _time(advance, None, repeats)
            row["train_step_steps_per_s"] = steps / t
            row["train_step_seconds"] = t
        rows.append(row)
        figures = "  ".join(f"{k[:-len('_steps_per_s')]} {v:12.0f}" for k, v in row.items() if k.endswith("_steps_per_s"))
        print(f"num_envs={n:6d} [{row['env_batching']}]  {figures} env-steps/s  compile {row['compile_s']}", flush=True)
    device = jax.devices()[0]
    return {
        "env": env_name, "preset": preset.name, "episode_length": env.episode_length,
        "backend": jax.default_backend(), "device": getattr(device, "device_kind", str(device)),
        "jax_version": jax.__version__, "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"), "repeats": repeats, "command": " ".join(sys.argv), "rows": rows,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="spots", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=int, nargs="+", help="default: 64 256 1024 on CPU, 1024 4096 16384 otherwise")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="what to time (default: all)")
    p.add_argument("--batching", choices=batching.BATCHING_MODES, help="override the preset's env_batching")
    p.add_argument("--json", help="also write the result here")
    args = p.parse_args(argv)
    sizes = args.num_envs or ([64, 256, 1024] if jax.default_backend() == "cpu" else [1024, 4096, 16384])
    result = measure(args.env, args.preset, sizes, args.repeats, tuple(args.parts), args.batching)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
