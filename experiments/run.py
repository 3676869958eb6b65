"""Train a domain-curious (or baseline) exploration policy and evaluate it.

    python -m experiments.run --env spots [--method domain_curiosity] [--preset auto]
                              [--seed 0] [--out DIR] [--resume DIR]
    python -m experiments.run --env scene --scene FILE.toml ...   (your own MJCF: docs/scene.md)

Writes into the run directory: config.json, metrics.jsonl (one line per iteration),
TensorBoard events (tb/), orbax checkpoints of the whole TrainState (checkpoints/),
summary.json and figures. Bad input gets one ``error:`` line and exit code 2, before
anything is written.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

from experiments.cli import ArgumentParser, UsageError, run_main



def build_parser() -> argparse.ArgumentParser:
    from domcur_jax.train import METHODS
    from experiments.configs.presets import PRESET_NAMES

    p = ArgumentParser(
        prog="python -m experiments.run",
        description="Train an exploration policy with domain curiosity (or a baseline) and evaluate it.",
    )
    p.add_argument("--env", help="environment name (see envs.names()); required unless --resume")
    p.add_argument("--scene", metavar="TOML", help="the scene file of --env scene (docs/scene.md)")
    p.add_argument("--method", default="domain_curiosity",
                   help=f"reward / collector: one of {', '.join(METHODS)} (default: domain_curiosity)")
    p.add_argument("--preset", default="auto",
                   help=f"size of the run: one of {', '.join(PRESET_NAMES)}; auto = cpu on a CPU, gpu otherwise")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", help="new run directory (default runs/<env>-<method>-seed<N>-<time>)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its latest checkpoint")
    p.add_argument("--iterations", type=int, help="train_step calls (default: the preset's)")
    p.add_argument("--num-envs", type=int, help="parallel episodes per iteration (default: the preset's)")
    p.add_argument("--eval-episodes", type=int, default=100, help="fresh evaluation episodes (default 100)")
    p.add_argument("--eval-steps", type=int, help="steps per evaluation episode (default: the training length)")
    p.add_argument("--checkpoint-every", type=int, default=100, help="iterations between checkpoints (default 100)")
    return p


@dataclasses.dataclass
class Plan:
    env_name: str
    preset_name: str
    description: str
    method: str
    seed: int
    iterations: int
    eval_episodes: int
    eval_steps: int | None
    checkpoint_every: int
    out: Path
    resume: bool
    train_config: Any
    env_overrides: dict = dataclasses.field(default_factory=dict)


def _positive(name: str, value: int | None) -> None:
    if value is not None and value <= 0:
        raise UsageError(f"{name} must be a positive integer, got {value}")


def _is_run_dir(path: Path) -> bool:
    return (path / "config.json").is_file()


def plan_from_args(args: argparse.Namespace) -> Plan:
    """Validate everything and decide what to do; raises UsageError, writes nothing."""
    import envs
    from domcur_jax.train import METHODS, TrainConfig
    from experiments.configs import scene as scene_presets

    for name in ("iterations", "num_envs", "eval_episodes", "eval_steps", "checkpoint_every"):
        _positive("--" + name.replace("_", "-"), getattr(args, name))
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.resume:
        if args.out:
            raise UsageError("--resume DIR continues DIR; do not combine it with --out")
        out = Path(args.resume)
        if not _is_run_dir(out):
            raise UsageError(f"--resume {out}: not a run directory (no config.json)")
        saved = json.loads((out / "config.json").read_text())
        env_name, preset_name, method = saved["env"], saved["preset"], saved["method"]
        seed, iterations = saved["seed"], args.iterations or saved["iterations"]
        num_envs = saved["train"]["num_envs"]
        scene = args.scene or saved.get("env_overrides", {}).get("scene")
    else:
        if not args.env:
            raise UsageError(f"--env is required; allowed: {', '.join(envs.names())}")
        env_name, preset_name, method, seed = args.env, args.preset, args.method, args.seed
        num_envs, iterations = args.num_envs, args.iterations
        out, scene = None, args.scene
    if env_name not in envs.names():
        raise UsageError(f"unknown environment {env_name!r}; allowed: {', '.join(envs.names())}")
    if method not in METHODS:
        raise UsageError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    try:
        preset = scene_presets.preset_for(env_name, preset_name, scene)
    except ValueError as error:
        raise UsageError(str(error)) from None
    try:
        train_config = dataclasses.replace(
            preset.train, method=method, num_envs=num_envs or preset.train.num_envs
        )
    except (TypeError, ValueError) as error:
        raise UsageError(str(error)) from None
    assert isinstance(train_config, TrainConfig)
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = Path(args.out) if args.out else Path("runs") / f"{env_name}-{method}-seed{seed}-{stamp}"
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} exists and is not a directory")
        if out.is_dir() and any(out.iterdir()):
            if _is_run_dir(out):
                raise UsageError(f"--out {out} is an existing run directory; continue it with --resume {out}")
            raise UsageError(f"--out {out} exists and is not a run directory (nor empty)")
    return Plan(
        env_name=env_name, preset_name=preset.name, description=preset.description, method=method,
        seed=seed, iterations=iterations or preset.iterations, eval_episodes=args.eval_episodes,
        eval_steps=args.eval_steps, checkpoint_every=args.checkpoint_every, out=out,
        resume=bool(args.resume), train_config=train_config, env_overrides=dict(preset.env_overrides),
    )


@dataclasses.dataclass(frozen=True)
class WarmStart:
    """A TrainState to continue from instead of a fresh ``init_fn`` state.

    Meant for the end of another run's model-only warm-up: nothing of the policy learns
    there, so the warm-up of a config that differs only in ``method`` is this run's own
    (domcur_jax.train; tests/test_train.py checks that curiosity continued from a
    domain-curiosity warm-up equals curiosity trained from the start). ``source`` says
    where it came from; config.json records it, and metrics.jsonl starts after it.
    """

    state: Any  # TrainState
    source: str


def _config_record(plan: Plan) -> dict:
    import jax

    return {
        "env": plan.env_name, "preset": plan.preset_name, "method": plan.method,
        "seed": plan.seed, "iterations": plan.iterations,
        "env_overrides": plan.env_overrides,
        "train": dataclasses.asdict(plan.train_config),
        "backend": jax.default_backend(), "jax_version": jax.__version__,
    }


def execute(plan: Plan, warm_start: WarmStart | None = None,
            on_state: Callable[[Any], None] | None = None) -> dict:
    """Train, checkpoint, evaluate; returns the summary (also written to summary.json).

    ``warm_start`` replaces the fresh initial state (not with a resumed plan);
    ``on_state(ts)`` sees the state after every train_step (it is donated to the next
    one: copy what you keep)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from tensorboardX import SummaryWriter
    from tqdm import tqdm

    import envs
    from domcur_jax import checkpoint, compilation_cache
    from domcur_jax.train import buffer_capacity, make_collect, make_train
    from experiments import plots
    from experiments.summaries import SUMMARIES

    compilation_cache.enable()
    env = envs.make(plan.env_name, **plan.env_overrides)
    config = plan.train_config
    print(f"[domcur-jax] env={plan.env_name} method={plan.method} preset={plan.preset_name} "
          f"({plan.description}) iterations={plan.iterations} backend={jax.default_backend()} seed={plan.seed}")
    capacity, message = buffer_capacity(env, config)
    if message:
        print(f"[domcur-jax] {message}")
    init_fn, train_step = make_train(env, config, buffer_episodes=capacity)
    ts = init_fn(jax.random.PRNGKey(plan.seed))
    plan.out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = plan.out / "checkpoints"
    if plan.resume:
        ts = checkpoint.restore(ckpt_dir, ts)
    else:
        record = _config_record(plan)
        if warm_start is not None:
            ts = jax.tree.map(jnp.array, warm_start.state)  # a device copy the run may donate
            record["warm_start"] = {"source": warm_start.source, "iteration": int(ts.iteration)}
            print(f"[domcur-jax] starting at iteration {int(ts.iteration)} from {warm_start.source}")
            checkpoint.save(ckpt_dir, ts)  # so that --resume works before the first periodic save
        (plan.out / "config.json").write_text(json.dumps(record, indent=2))
    start = int(ts.iteration)
    writer = SummaryWriter(str(plan.out / "tb"))
    steps_per_iteration = config.num_envs * env.episode_length
    t0 = time.time()
    metrics: dict[str, float] = {}
    with open(plan.out / "metrics.jsonl", "a") as log, tqdm(
        total=plan.iterations, initial=start, desc="train", dynamic_ncols=True
    ) as bar:
        for iteration in range(start, plan.iterations):
            ts, raw = train_step(ts)
            if on_state is not None:
                on_state(ts)
            metrics = {k: float(v) for k, v in jax.device_get(raw).items()}
            metrics["iteration"] = iteration + 1
            metrics["env_steps"] = (iteration + 1) * steps_per_iteration
            metrics["wall_s"] = time.time() - t0
            log.write(json.dumps(metrics) + "\n")
            log.flush()
            for key, value in metrics.items():
                writer.add_scalar(f"train/{key}", value, iteration + 1)
            bar.set_postfix(model_loss=f"{metrics['model_loss']:.3f}", r_cur=f"{metrics['r_cur']:.4f}",
                            ret=f"{metrics['episode_return']:.3g}")
            bar.update(1)
            if (iteration + 1) % plan.checkpoint_every == 0:
                checkpoint.save(ckpt_dir, ts)
    writer.close()
    checkpoint.save(ckpt_dir, ts)
    train_seconds = time.time() - t0

    eval_env = env.replace(episode_length=plan.eval_steps) if plan.eval_steps else env
    collect = jax.jit(make_collect(eval_env, config, plan.eval_episodes))
    rollout = collect(ts, jax.random.fold_in(jax.random.PRNGKey(plan.seed), 10**6))
    summary: dict[str, Any] = {
        "env": plan.env_name, "method": plan.method, "preset": plan.preset_name,
        "seed": plan.seed, "iterations": plan.iterations, "train_seconds": round(train_seconds, 1),
        "eval_episodes": plan.eval_episodes,
        "nonfinite_episodes": int(ts.nonfinite_episodes),
        "final_metrics": metrics,
        "eval_mean_r_cur_per_step": float(np.mean(np.asarray(rollout.eps_pre - rollout.eps_post))),
    }
    summary.update(SUMMARIES[plan.env_name](eval_env, rollout))
    figure_name, draw = plots.RUN_FIGURES[plan.env_name]
    draw(eval_env, rollout, plan.out / figure_name, title=f"{plan.env_name}: {plan.method} (5 evaluation episodes)")
    (plan.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "final_metrics"}, indent=2))
    print(f"[domcur-jax] run directory: {plan.out}")
    return summary


def main(argv: list[str] | None = None) -> int:
    from domcur_jax.checkpoint import CheckpointError  # a mismatched checkpoint: one clear line

    return run_main(build_parser(), plan_from_args, execute, argv, execute_errors=(CheckpointError,))


if __name__ == "__main__":
    sys.exit(main())
