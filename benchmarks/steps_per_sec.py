"""Env-steps per second of (1) the environment alone, (2) the rollout with pre/post model
predictions and rewards, (3) the full train_step, at several num_envs.

    python -m benchmarks.steps_per_sec --env spots [--num-envs 64 256 1024] [--repeats 5]
                                       [--preset auto] [--parts env rollout train]
                                       [--batching auto] [--warmup-calls 3]
                                       [--overrides JSON] [--env-overrides JSON]
                                       [--train-phases train_step_warmup train_step]
                                       [--no-cache] [--json OUT.json]

Each figure is the median over ``--repeats`` timed calls after one compile call and
``--warmup-calls`` untimed calls (the first calls of a fresh process run slower than later
ones); compile times are reported separately. The train_step is timed in both of its phases, each from a fresh
state: ``train_step_warmup`` at iteration 0 (the model-only warm-up: no policy change,
``model_warmup_epochs`` model passes) and ``train_step`` after the warm-up and the clip
ramp (the PPO phase, ``model_epochs`` passes). All parts are measured in one process
so their ratios are comparable on a noisy machine. ``--parts env`` times only the
environment (random actions, the config's batching mode); ``--batching`` overrides the
preset's ``env_batching`` (e.g. to compare ``map`` and ``map_vmap`` on the CPU);
``--env-overrides`` sets env fields (e.g. findbox's ``solver_iterations``). Each row also
reports the train_step's first-call compile time (``train_step_compile``: trace+lower and
XLA compile); with the persistent cache warm that is a cache load, so ``--no-cache`` gives
the cold figure. The result records where and from what it was measured
(``benchmarks.common.metadata``). The functions (``setup``, ``sized``, ``measure_row``) are
what ``benchmarks.peers`` reuses.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp

import envs
from benchmarks import common
from domcur_jax import batching, compilation_cache
from domcur_jax.collect import make_collect
from domcur_jax.config import TrainConfig
from domcur_jax.train import make_train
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
# The two phases of the train_step, each timed from a fresh state (see the module docstring).
TRAIN_PHASES = ("train_step_warmup", "train_step")


def setup(env_name: str, preset_name: str, overrides: dict | None = None,
          env_overrides: dict | None = None, cache: bool = True) -> tuple[presets.Preset, TrainConfig, Any]:
    """(preset, its TrainConfig with ``overrides``, the env with the preset's and ``env_overrides``).

    ``cache`` turns on the persistent compilation cache (off: cold compile times)."""
    if cache:
        compilation_cache.enable()
    preset = presets.get(env_name, preset_name)
    base, _ = presets.with_overrides(preset, overrides or {})
    env = envs.make(env_name, **{**preset.env_overrides, **(env_overrides or {})})
    return preset, base, env


def sized(base: TrainConfig, num_envs: int, batching: str | None = None) -> TrainConfig:
    """``base`` at ``num_envs`` (the buffer grown to hold 4 iterations), batching overridden."""
    config = dataclasses.replace(base, num_envs=num_envs, buffer_episodes=max(4 * num_envs, base.buffer_episodes))
    return config if batching is None else dataclasses.replace(config, env_batching=batching)


def measure_row(env, config: TrainConfig, repeats: int, parts: tuple[str, ...] = PARTS,
                warmup_calls: int = 3, train_phases: tuple[str, ...] = TRAIN_PHASES) -> dict:
    """One row of figures for ``config.num_envs`` environments (see the module docstring).

    ``compile_s`` holds each part's first call (compile + one run; for the train_step, one
    run of the compiled function); ``train_step_compile`` is the train_step's first-call
    compile time split into trace+lower and XLA compile (a persistent-cache hit makes the
    latter small: pass ``--no-cache`` for a cold figure).
    """
    n = config.num_envs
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
        row["train_step_compile"], compiled = compile_time(train_step, init_fn(jax.random.PRNGKey(0)))
        # train_step consumes its state: time successive iterations, from a fresh state
        # set to the first iteration of each phase (one compiled function serves both).
        first = {"train_step_warmup": 0, "train_step": config.model_warmup + config.clip_ramp}
        for label in train_phases:
            ts = init_fn(jax.random.PRNGKey(0))
            state = {"ts": ts.replace(iteration=jnp.full_like(ts.iteration, first[label]))}

            def advance(_):
                state["ts"], metrics = compiled(state["ts"])
                return metrics

            row["compile_s"][label], t = timed(advance, None)
            row[f"{label}_steps_per_s"] = steps / t
            row[f"{label}_seconds"] = t
    figures = "  ".join(f"{k[:-len('_steps_per_s')]} {v:12.0f}" for k, v in row.items() if k.endswith("_steps_per_s"))
    print(f"num_envs={n:6d} [{row['env_batching']}]  {figures} env-steps/s  compile {row['compile_s']}"
          f"{'  train_step ' + str(row['train_step_compile']) if 'train_step_compile' in row else ''}", flush=True)
    return row


def compile_time(jitted, *args) -> tuple[dict, Any]:
    """({"lower_s", "compile_s"}, the compiled function): seconds to trace+lower and to
    XLA-compile ``jitted`` for ``args`` (nothing is run; call the compiled function)."""
    t0 = time.perf_counter()
    lowered = jitted.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return {"lower_s": round(t1 - t0, 2), "compile_s": round(t2 - t1, 2)}, compiled


def measure(env_name: str, preset_name: str, sizes: list[int], repeats: int,
            parts: tuple[str, ...] = PARTS, batching: str | None = None, warmup_calls: int = 3,
            overrides: dict | None = None, env_overrides: dict | None = None,
            train_phases: tuple[str, ...] = TRAIN_PHASES, cache: bool = True) -> dict:
    preset, base, env = setup(env_name, preset_name, overrides, env_overrides, cache)
    rows = [measure_row(env, sized(base, n, batching), repeats, parts, warmup_calls, train_phases)
            for n in sizes]
    return {
        "env": env_name, "preset": preset.name, "episode_length": env.episode_length,
        **common.metadata(), "repeats": repeats, "warmup_calls": warmup_calls,
        "overrides": overrides or {}, "env_overrides": env_overrides or {}, "rows": rows,
    }


def json_arg(parser: argparse.ArgumentParser, name: str, text: str) -> dict:
    try:
        value = json.loads(text)
    except ValueError as e:
        parser.error(f"bad {name} {text!r}: {e}")
    if not isinstance(value, dict):
        parser.error(f"{name} must be a JSON object, got {text!r}")
    return value


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.steps_per_sec", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="spots", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=int, nargs="+", help="default: 64 256 1024 on CPU, 1024 4096 16384 otherwise")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--warmup-calls", type=int, default=3, help="untimed calls after the compile call")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="what to time (default: all)")
    p.add_argument("--batching", choices=batching.BATCHING_MODES, help="override the preset's env_batching")
    p.add_argument("--overrides", default="{}",
                   help='JSON of preset overrides, as benchmarks.seed_sweep takes, e.g. \'{"model_epochs": 8}\'')
    p.add_argument("--env-overrides", default="{}",
                   help='JSON of env field overrides on top of the preset\'s, e.g. \'{"solver_iterations": 2}\'')
    p.add_argument("--train-phases", nargs="+", choices=TRAIN_PHASES, default=list(TRAIN_PHASES),
                   help="which train_step phases to time (default: both)")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache (cold compiles)")
    p.add_argument("--json", help="also write the result here")
    args = p.parse_args(argv)
    sizes = args.num_envs or ([64, 256, 1024] if jax.default_backend() == "cpu" else [1024, 4096, 16384])
    if args.repeats <= 0 or args.warmup_calls < 0 or any(n <= 0 for n in sizes):
        p.error("--repeats and --num-envs must be positive, --warmup-calls non-negative")
    overrides = json_arg(p, "--overrides", args.overrides)
    env_overrides = json_arg(p, "--env-overrides", args.env_overrides)
    try:
        presets.with_overrides(presets.get(args.env, args.preset), overrides)
    except (ValueError, TypeError) as e:
        p.error(f"bad --overrides {args.overrides!r}: {e}")
    result = measure(args.env, args.preset, sizes, args.repeats, tuple(args.parts), args.batching,
                     args.warmup_calls, overrides, env_overrides, tuple(args.train_phases), not args.no_cache)
    print(json.dumps(result, indent=2))
    if args.json:
        common.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
