"""Train a domain-curious (or baseline) exploration policy and evaluate it.

    python -m experiments.run --env spots [--method domain_curiosity] [--preset auto]
                              [--seed 0 | --seeds 0 1 2 3] [--out DIR] [--resume DIR]

Writes into the run directory: config.json, metrics.jsonl (one line per iteration),
TensorBoard events (tb/), orbax checkpoints of the whole TrainState (checkpoints/), a
lean policy export (policy/: the final state without the model's replay buffer, what
``experiments.evaluate --runs`` needs), summary.json and a figure. ``--seeds`` trains the
seeds as one vmapped train_step (one compile) into one such run directory per seed
(``DIR/seed<s>``), with seeds.json and an aggregate summary.json in ``DIR``. Bad input gets
one ``error:`` line and exit code 2, before anything is written.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from experiments.cli import ArgumentParser, UsageError, run_main

# The one figure per env that says whether the exploration worked (aggregated over seeds).
KEY_FIGURES = {"spots": "all_spots_fraction", "findbox": "box_touched_fraction",
               "fetchslide": "puck_moved_fraction"}
SEEDS_FILE = "seeds.json"  # marks a directory of per-seed runs trained together


def build_parser() -> argparse.ArgumentParser:
    from domcur_jax.train import METHODS
    from experiments.configs.presets import PRESET_NAMES

    p = ArgumentParser(
        prog="python -m experiments.run",
        description="Train an exploration policy with domain curiosity (or a baseline) and evaluate it.",
    )
    p.add_argument("--env", help="environment name (see envs.names()); required unless --resume")
    p.add_argument("--method", default="domain_curiosity",
                   help=f"reward / collector: one of {', '.join(METHODS)} (default: domain_curiosity)")
    p.add_argument("--preset", default="auto",
                   help=f"size of the run: one of {', '.join(PRESET_NAMES)}; auto = cpu on a CPU, gpu otherwise")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S",
                   help="several seeds trained together in one vmapped train_step, one run directory each "
                        "(DIR/seed<s>) and an aggregate summary in DIR; excludes --seed")
    p.add_argument("--out", help="new run directory (default runs/<env>-<method>-seed<N>-<time>)")
    p.add_argument("--resume", metavar="DIR", help="continue the run (or --seeds directory) in DIR from its latest checkpoint")
    p.add_argument("--iterations", type=int, help="train_step calls (default: the preset's)")
    p.add_argument("--num-envs", type=int, help="parallel episodes per iteration (default: the preset's)")
    p.add_argument("--eval-episodes", type=int, default=100, help="fresh evaluation episodes (default 100)")
    p.add_argument("--eval-steps", type=int, help="steps per evaluation episode (default: the training length)")
    p.add_argument("--checkpoint-every", type=int, default=100,
                   help="iterations between full checkpoints (default 100); 0 = none, only the final lean "
                        "policy export (policy/): small enough to copy, enough for experiments.evaluate, "
                        "but the run cannot be resumed")
    return p


@dataclasses.dataclass
class Plan:
    """One run directory: one seed's training, checkpoints and evaluation."""

    env_name: str
    preset_name: str
    description: str
    method: str
    seed: int
    iterations: int
    eval_episodes: int
    eval_steps: int | None
    checkpoint_every: int  # 0: no full checkpoints, only the final policy export
    out: Path
    resume: bool
    train_config: Any
    env_overrides: dict = dataclasses.field(default_factory=dict)
    seed_group: list[int] | None = None  # the seeds it was trained with, under one vmap


@dataclasses.dataclass
class SeedsPlan:
    """Several seeds' runs, trained as one vmapped train_step; ``runs[i].out`` lie in ``out``."""

    out: Path
    runs: list[Plan]

    @property
    def seeds(self) -> list[int]:
        return [run.seed for run in self.runs]


def _positive(name: str, value: int | None) -> None:
    if value is not None and value <= 0:
        raise UsageError(f"{name} must be a positive integer, got {value}")


def _is_run_dir(path: Path) -> bool:
    return (path / "config.json").is_file()


def _is_seeds_dir(path: Path) -> bool:
    return (path / SEEDS_FILE).is_file()


def _check_numbers(args: argparse.Namespace) -> None:
    for name in ("iterations", "num_envs", "eval_episodes", "eval_steps"):
        _positive("--" + name.replace("_", "-"), getattr(args, name))
    if args.checkpoint_every < 0:
        raise UsageError(f"--checkpoint-every must be >= 0, got {args.checkpoint_every}")
    if args.seed is not None and args.seeds is not None:
        raise UsageError("--seed and --seeds exclude each other: one seed with --seed S, several with --seeds S ...")
    for seed in ([args.seed] if args.seed is not None else []) + (args.seeds or []):
        if seed < 0:
            raise UsageError(f"seeds must be >= 0, got {seed}")
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        raise UsageError(f"--seeds repeats a seed: {' '.join(map(str, args.seeds))}")


def _check_new_out(out: Path, flag: str = "--out") -> None:
    """A new run goes into a new or empty directory, never over earlier results."""
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise UsageError(f"{flag} {out}: {parent} is a file, not a directory")
    if out.exists() and not out.is_dir():
        raise UsageError(f"{flag} {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if _is_run_dir(out) or _is_seeds_dir(out):
            raise UsageError(f"{flag} {out} is an existing run directory; continue it with --resume {out}")
        raise UsageError(f"{flag} {out} exists and is not a run directory (nor empty)")


def plan_from_args(args: argparse.Namespace) -> Plan | SeedsPlan:
    """Validate everything and decide what to do; raises UsageError, writes nothing."""
    _check_numbers(args)
    if args.resume:
        return _plan_resume(args)
    return _plan_new(args)


def _plan_new(args: argparse.Namespace) -> Plan | SeedsPlan:
    import envs
    from domcur_jax.train import METHODS, TrainConfig
    from experiments.configs import presets

    if not args.env:
        raise UsageError(f"--env is required; allowed: {', '.join(envs.names())}")
    env_name, method = args.env, args.method
    if env_name not in envs.names():
        raise UsageError(f"unknown environment {env_name!r}; allowed: {', '.join(envs.names())}")
    if method not in METHODS:
        raise UsageError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    try:
        preset = presets.get(env_name, args.preset)
        train_config = dataclasses.replace(preset.train, method=method,
                                           num_envs=args.num_envs or preset.train.num_envs)
    except (TypeError, ValueError) as error:
        raise UsageError(str(error)) from None
    assert isinstance(train_config, TrainConfig)
    stamp = time.strftime("%Y%m%d-%H%M%S")

    def run_plan(seed: int, out: Path, seed_group: list[int] | None = None) -> Plan:
        return Plan(
            env_name=env_name, preset_name=preset.name, description=preset.description, method=method,
            seed=seed, iterations=args.iterations or preset.iterations, eval_episodes=args.eval_episodes,
            eval_steps=args.eval_steps, checkpoint_every=args.checkpoint_every, out=out, resume=False,
            train_config=train_config, env_overrides=dict(preset.env_overrides), seed_group=seed_group,
        )

    if args.seeds is None:
        seed = args.seed or 0
        out = Path(args.out) if args.out else Path("runs") / f"{env_name}-{method}-seed{seed}-{stamp}"
        _check_new_out(out)
        return run_plan(seed, out)
    names = "-".join(map(str, args.seeds))
    out = Path(args.out) if args.out else Path("runs") / f"{env_name}-{method}-seeds{names}-{stamp}"
    _check_new_out(out)
    return SeedsPlan(out, [run_plan(s, out / f"seed{s}", list(args.seeds)) for s in args.seeds])


def _saved_run(out: Path) -> Plan:
    """The plan recorded in a run directory's config.json, to continue it."""
    from experiments.configs import presets

    saved = json.loads((out / "config.json").read_text())
    preset = presets.get(saved["env"], saved["preset"])
    train_config = dataclasses.replace(preset.train, method=saved["method"], num_envs=saved["train"]["num_envs"])
    return Plan(
        env_name=saved["env"], preset_name=preset.name, description=preset.description, method=saved["method"],
        seed=saved["seed"], iterations=saved["iterations"], eval_episodes=saved.get("eval_episodes", 100),
        eval_steps=saved.get("eval_steps"), checkpoint_every=saved.get("checkpoint_every", 100), out=out,
        resume=True, train_config=train_config, env_overrides=dict(preset.env_overrides),
        seed_group=saved.get("seed_group"),
    )


def _plan_resume(args: argparse.Namespace) -> Plan | SeedsPlan:
    if args.out:
        raise UsageError("--resume DIR continues DIR; do not combine it with --out")
    out = Path(args.resume)
    if _is_seeds_dir(out):
        seeds = json.loads((out / SEEDS_FILE).read_text())["seeds"]
        runs = [_saved_run(out / f"seed{s}") for s in seeds]
    elif _is_run_dir(out):
        runs = [_saved_run(out)]
    else:
        raise UsageError(f"--resume {out}: not a run directory (no config.json)")
    for run in runs:
        run.iterations = args.iterations or run.iterations
    return SeedsPlan(out, runs) if _is_seeds_dir(out) else runs[0]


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

    record = {
        "env": plan.env_name, "preset": plan.preset_name, "method": plan.method,
        "seed": plan.seed, "iterations": plan.iterations,
        "eval_episodes": plan.eval_episodes, "eval_steps": plan.eval_steps,
        "checkpoint_every": plan.checkpoint_every,
        "env_overrides": plan.env_overrides,
        "train": dataclasses.asdict(plan.train_config),
        "backend": jax.default_backend(), "jax_version": jax.__version__,
    }
    if plan.seed_group is not None:
        record["seed_group"] = plan.seed_group
    return record


# --- seeds: one run or a vmapped batch of runs ------------------------------------------------


def seed_keys(seeds: Sequence[int]):
    """(len(seeds), 2) keys; row i is ``jax.random.PRNGKey(seeds[i])``, the key of ``--seed s``."""
    import jax
    import jax.numpy as jnp

    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)))


def batched(init_fn: Callable, train_step: Callable) -> tuple[Callable, Callable]:
    """``init(keys)`` and ``step(ts)`` over a leading seed axis: one compile for all seeds;
    the step donates its input state, as make_train's does."""
    import jax

    return jax.jit(jax.vmap(init_fn)), jax.jit(jax.vmap(train_step), donate_argnums=0)


def seed_slice(tree: Any, i: int) -> Any:
    """Seed ``i``'s part of a batched pytree (state, metrics or rollout)."""
    import jax

    return jax.tree.map(lambda x: x[i], tree)


@dataclasses.dataclass(frozen=True)
class Trainer:
    """How the training loop sees its runs: one plain train_step, or a vmapped batch of seeds."""

    init: Callable  # keys (K, 2) -> state (batched: leading K axis)
    step: Callable  # state -> (state, metrics)
    is_batch: bool

    @classmethod
    def build(cls, init_fn: Callable, train_step: Callable, is_batch: bool) -> "Trainer":
        if is_batch:
            return cls(*batched(init_fn, train_step), True)
        return cls(lambda keys: init_fn(keys[0]), train_step, False)

    def split(self, tree: Any, count: int) -> list:
        return [seed_slice(tree, i) for i in range(count)] if self.is_batch else [tree]

    def join(self, trees: list) -> Any:
        import jax
        import jax.numpy as jnp

        return jax.tree.map(lambda *xs: jnp.stack(xs), *trees) if self.is_batch else trees[0]


# --- one run directory's files -----------------------------------------------------------------


class RunFiles:
    """The files one run directory accumulates while training: metrics.jsonl, TensorBoard
    events, full checkpoints (every ``checkpoint_every`` iterations) and the policy export."""

    def __init__(self, plan: Plan, steps_per_iteration: int):
        from tensorboardX import SummaryWriter

        self.plan = plan
        self.steps_per_iteration = steps_per_iteration
        self.log = open(plan.out / "metrics.jsonl", "a")
        self.writer = SummaryWriter(str(plan.out / "tb"))
        self.metrics: dict[str, float] = {}

    @property
    def checkpoints(self) -> Path:
        return self.plan.out / "checkpoints"

    def record(self, iteration: int, raw: dict, wall_s: float) -> None:
        """Log the metrics of completed iteration ``iteration`` (1-based)."""
        metrics = {k: float(v) for k, v in raw.items()}
        metrics["iteration"] = iteration
        metrics["env_steps"] = iteration * self.steps_per_iteration
        metrics["wall_s"] = wall_s
        self.log.write(json.dumps(metrics) + "\n")
        self.log.flush()
        for key, value in metrics.items():
            self.writer.add_scalar(f"train/{key}", value, iteration)
        self.metrics = metrics

    def periodic_checkpoint(self, ts: Any, iteration: int) -> None:
        every = self.plan.checkpoint_every
        if every and iteration % every == 0:
            self.save(ts)

    def save(self, ts: Any) -> None:
        from domcur_jax import checkpoint

        if self.plan.checkpoint_every:
            checkpoint.save(self.checkpoints, ts)
        self.writer.flush()

    def finish(self, ts: Any) -> None:
        """The final full checkpoint (unless --checkpoint-every 0) and the policy export."""
        from domcur_jax import checkpoint

        self.save(ts)
        checkpoint.save_policy(self.plan.out / "policy", ts)
        self.close()

    def close(self) -> None:
        self.writer.close()
        self.log.close()


def _start_state(plan: Plan, fresh: Any, warm_start: WarmStart | None) -> Any:
    """The state a run starts from: its checkpoint (resume), a warm start, or ``fresh``;
    writes config.json for a new run."""
    import jax
    import jax.numpy as jnp

    from domcur_jax import checkpoint

    plan.out.mkdir(parents=True, exist_ok=True)
    if plan.resume:
        return checkpoint.restore(plan.out / "checkpoints", fresh)
    record = _config_record(plan)
    ts = fresh
    if warm_start is not None:
        ts = jax.tree.map(jnp.array, warm_start.state)  # a device copy the run may donate
        record["warm_start"] = {"source": warm_start.source, "iteration": int(ts.iteration)}
        print(f"[domcur-jax] starting at iteration {int(ts.iteration)} from {warm_start.source}")
        checkpoint.save(plan.out / "checkpoints", ts)  # so that --resume works before the first periodic save
    (plan.out / "config.json").write_text(json.dumps(record, indent=2))
    return ts


def _evaluate(plan: Plan, env: Any, collect: Callable, ts: Any, files: RunFiles, train_seconds: float) -> dict:
    """Evaluate one run's policy on fresh episodes; writes summary.json and the figure."""
    import jax
    import numpy as np

    from experiments import plots
    from experiments.summaries import SUMMARIES

    rollout = collect(ts, jax.random.fold_in(jax.random.PRNGKey(plan.seed), 10**6))
    summary: dict[str, Any] = {
        "env": plan.env_name, "method": plan.method, "preset": plan.preset_name,
        "seed": plan.seed, "iterations": plan.iterations, "train_seconds": round(train_seconds, 1),
        "eval_episodes": plan.eval_episodes,
        "nonfinite_episodes": int(ts.nonfinite_episodes),
        "final_metrics": files.metrics,
        "eval_mean_r_cur_per_step": float(np.mean(np.asarray(rollout.eps_pre - rollout.eps_post))),
    }
    summary.update(SUMMARIES[plan.env_name](env, rollout))
    figure_name, draw = plots.RUN_FIGURES[plan.env_name]
    draw(env, rollout, plan.out / figure_name, title=f"{plan.env_name}: {plan.method} (5 evaluation episodes)")
    (plan.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def seeds_summary(env_name: str, summaries: list[dict]) -> dict:
    """The aggregate of several seeds' summaries: the env's key figure per seed, mean, min."""
    key = KEY_FIGURES[env_name]
    values = {str(s["seed"]): s[key] for s in summaries}
    first = summaries[0]
    return {
        "env": env_name, "method": first["method"], "preset": first["preset"], "iterations": first["iterations"],
        "seeds": [s["seed"] for s in summaries], "runs": [f"seed{s['seed']}" for s in summaries],
        "key_figure": key, "per_seed": values,
        "mean": sum(values.values()) / len(values), "min": min(values.values()),
        "train_seconds": first["train_seconds"],
    }


def execute(plan: Plan | SeedsPlan, warm_start: WarmStart | None = None,
            on_state: Callable[[Any], None] | None = None) -> dict:
    """Train, checkpoint, evaluate; returns the summary (also written to summary.json; for
    several seeds the aggregate, in the parent directory).

    ``warm_start`` replaces the fresh initial state (one new run only); ``on_state(ts)``
    sees the state after every train_step (it is donated to the next one: copy what you
    keep)."""
    import jax

    import envs
    from domcur_jax import compilation_cache
    from domcur_jax.train import buffer_capacity, make_collect, make_train
    from tqdm import tqdm

    runs = plan.runs if isinstance(plan, SeedsPlan) else [plan]
    is_batch = isinstance(plan, SeedsPlan)
    if warm_start is not None and (is_batch or plan.resume):
        raise ValueError("warm_start is for one new run")
    first = runs[0]
    compilation_cache.enable()
    env = envs.make(first.env_name, **first.env_overrides)
    config = first.train_config
    seeds_text = f"seeds={' '.join(str(r.seed) for r in runs)}" if is_batch else f"seed={first.seed}"
    print(f"[domcur-jax] env={first.env_name} method={first.method} preset={first.preset_name} "
          f"({first.description}) iterations={first.iterations} backend={jax.default_backend()} {seeds_text}")
    capacity, message = buffer_capacity(env, config)
    if message:
        print(f"[domcur-jax] {message}")
    init_fn, train_step = make_train(env, config, buffer_episodes=capacity)
    trainer = Trainer.build(init_fn, train_step, is_batch)
    fresh = trainer.split(trainer.init(seed_keys([r.seed for r in runs])), len(runs))
    if is_batch:
        plan.out.mkdir(parents=True, exist_ok=True)
        (plan.out / SEEDS_FILE).write_text(json.dumps({"seeds": plan.seeds}, indent=2))
    ts = trainer.join([_start_state(r, f, warm_start) for r, f in zip(runs, fresh)])
    start = int(trainer.split(ts, len(runs))[0].iteration)
    steps_per_iteration = config.num_envs * env.episode_length
    files = [RunFiles(r, steps_per_iteration) for r in runs]
    t0 = time.time()
    with tqdm(total=first.iterations, initial=start, desc="train", dynamic_ncols=True) as bar:
        for iteration in range(start + 1, first.iterations + 1):
            ts, raw = trainer.step(ts)
            if on_state is not None:
                on_state(ts)
            raw = jax.device_get(raw)
            states = trainer.split(ts, len(runs))
            for f, m, s in zip(files, trainer.split(raw, len(runs)), states):
                f.record(iteration, m, time.time() - t0)
                f.periodic_checkpoint(s, iteration)
            bar.set_postfix(model_loss=f"{files[0].metrics['model_loss']:.3f}",
                            r_cur=f"{files[0].metrics['r_cur']:.4f}",
                            ret=f"{files[0].metrics['episode_return']:.3g}")
            bar.update(1)
    states = trainer.split(ts, len(runs))
    for f, s in zip(files, states):
        f.finish(s)
    train_seconds = time.time() - t0

    eval_env = env.replace(episode_length=first.eval_steps) if first.eval_steps else env
    collect = jax.jit(make_collect(eval_env, config, first.eval_episodes))
    summaries = [_evaluate(r, eval_env, collect, s, f, train_seconds) for r, s, f in zip(runs, states, files)]
    for summary in summaries:
        print(json.dumps({k: v for k, v in summary.items() if k != "final_metrics"}, indent=2))
    if not is_batch:
        print(f"[domcur-jax] run directory: {first.out}")
        return summaries[0]
    aggregate = seeds_summary(first.env_name, summaries)
    (plan.out / "summary.json").write_text(json.dumps(aggregate, indent=2))
    print(json.dumps(aggregate, indent=2))
    print(f"[domcur-jax] run directories: {', '.join(str(r.out) for r in runs)}; aggregate: {plan.out / 'summary.json'}")
    return aggregate


def main(argv: list[str] | None = None) -> int:
    from domcur_jax.checkpoint import CheckpointError  # a mismatched checkpoint: one clear line

    return run_main(build_parser(), plan_from_args, execute, argv, execute_errors=(CheckpointError,))


if __name__ == "__main__":
    sys.exit(main())
