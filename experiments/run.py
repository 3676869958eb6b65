"""Train a domain-curious (or baseline) exploration policy and evaluate it.

    python -m experiments.run --env spots [--method domain_curiosity] [--preset auto]
                              [--seed 0 | --seeds 0 1 2 3] [--out DIR] [--resume DIR]
    python -m experiments.run --env scene --scene FILE.toml ...   (your own MJCF: docs/scene.md)

Writes into the run directory: config.json, metrics.jsonl (one line per iteration),
TensorBoard events (tb/), orbax checkpoints of the whole TrainState (checkpoints/), a
lean policy export (policy/: the final state without the model's replay buffer, what
``experiments.evaluate --runs`` needs), summary.json, a figure of evaluation episodes and
learning_curves.png (from metrics.jsonl). ``--seeds`` trains the
seeds as one vmapped train_step (one compile) into one such run directory per seed
(``DIR/seed<s>``), with seeds.json and an aggregate summary.json in ``DIR``.

``--resume DIR`` continues from the newest intact checkpoint with the settings config.json
recorded (only ``--iterations`` may change, to extend the run); metrics.jsonl and
TensorBoard are cut back to that checkpoint, so every iteration is logged once. A finished
run is left as it is. SIGINT / SIGTERM finish the current iteration, checkpoint it and
exit with 130 (a second one exits at once). Bad input gets one ``error:`` line and exit
code 2, before anything is written.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import Any, Callable

from domcur_jax.distributed import is_primary
from experiments.cli import ArgumentParser, UsageError, non_negative_int, positive_int, run_main
from experiments.run_eval import evaluation_collect, evaluation_env, evaluation_key
from experiments.run_files import (RunFiles, Trainer, keep_earlier_results, read_metrics, seed_keys,
                                   write_atomically)
from experiments.run_plan import DEFAULTS, KEY_FIGURES, SEEDS_FILE, Plan, SeedsPlan, plan_from_args


FIGURE_EPISODES = 5  # evaluation episodes drawn in the run's figure


def _help_epilog() -> str:
    import envs
    from domcur_jax.train import METHODS
    from experiments.evaluate import COLLECTORS

    lines = [f"environments: {', '.join(envs.names())}", f"methods: {', '.join(METHODS)}",
             "collectors of `python -m experiments.evaluate --collectors`:"]
    lines += [f"  {env}: {', '.join(name for name, _ in rows)}" for env, rows in sorted(COLLECTORS.items())]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    import envs
    from domcur_jax.train import METHODS
    from experiments.configs.presets import PRESET_NAMES

    p = ArgumentParser(
        prog="python -m experiments.run",
        description="Train an exploration policy with domain curiosity (or a baseline) and evaluate it.",
        epilog=_help_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--env", help=f"environment: one of {', '.join(envs.names())}; required unless --resume")
    p.add_argument("--scene", metavar="TOML", help="the scene file of --env scene (docs/scene.md)")
    p.add_argument("--method",
                   help=f"reward / collector: one of {', '.join(METHODS)} (default: {DEFAULTS['method']})")
    p.add_argument("--preset",
                   help=f"settings and size of the run: one of {', '.join(PRESET_NAMES)}; auto (the default) = cpu "
                        "on a CPU, gpu otherwise; paper = the paper's stated settings, sized like auto")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S",
                   help="several seeds trained together in one vmapped train_step, one run directory each "
                        "(DIR/seed<s>) and an aggregate summary in DIR; excludes --seed")
    p.add_argument("--out", help="new run directory (default runs/<env>-<method>-seed<N>-<time>)")
    p.add_argument("--resume", metavar="DIR", help="continue the run (or --seeds directory) in DIR from its latest checkpoint")
    p.add_argument("--iterations", type=positive_int, help="train_step calls (default: the preset's)")
    p.add_argument("--num-envs", type=positive_int, help="parallel episodes per iteration (default: the preset's)")
    p.add_argument("--eval-episodes", type=positive_int, help="fresh evaluation episodes (default 100)")
    p.add_argument("--eval-steps", type=positive_int, help="steps per evaluation episode (default: the training length)")
    p.add_argument("--devices", type=positive_int, metavar="N",
                   help="split the parallel episodes and the model buffer over the first N devices (default: "
                        "all visible, of every host of a multi-host run; README, 'Several devices and hosts')")
    p.add_argument("--checkpoint-every", type=non_negative_int,
                   help="iterations between full checkpoints (default 100); 0 = none, only the final lean "
                        "policy export (policy/): small enough to copy, enough for experiments.evaluate, "
                        "but the run cannot be resumed")
    return p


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
        "devices": plan.devices,  # of the first segment; a resume may use another count
    }
    if plan.seed_group is not None:
        record["seed_group"] = plan.seed_group
    return record



def _restore(plan: Plan, fresh: Any) -> Any:
    """The run's newest intact checkpoint; newer unreadable ones are named and set aside
    (moved, not deleted) so that their iterations can be saved anew."""
    from domcur_jax import checkpoint

    directory = plan.out / "checkpoints"
    restored = checkpoint.restore_intact(directory, fresh)
    for step, why in restored.skipped:
        if not is_primary():  # one process moves it
            continue
        moved = checkpoint.set_aside(directory, step)
        print(f"[domcur-jax] checkpoint {directory / str(step)} is unreadable ({why}); moved it to {moved} "
              f"and continue from {directory / str(restored.step)}")
    return restored.state


def _start_state(plan: Plan, fresh: Any, warm_start: WarmStart | None) -> Any:
    """The state a run starts from: its checkpoint (resume), a warm start, or ``fresh``;
    writes config.json for a new run (and the extended length for a resumed one)."""
    import jax
    import jax.numpy as jnp

    from domcur_jax import checkpoint

    plan.out.mkdir(parents=True, exist_ok=True)
    if plan.resume:
        record = json.loads((plan.out / "config.json").read_text())
        if record["iterations"] != plan.iterations and is_primary():
            record["iterations"] = plan.iterations
            write_atomically(plan.out / "config.json", json.dumps(record, indent=2))
        return _restore(plan, fresh)
    record = _config_record(plan)
    ts = fresh
    if warm_start is not None:
        ts = jax.tree.map(jnp.array, warm_start.state)  # a device copy the run may donate
        record["warm_start"] = {"source": warm_start.source, "iteration": int(ts.iteration)}
        print(f"[domcur-jax] starting at iteration {int(ts.iteration)} from {warm_start.source}")
        checkpoint.save(plan.out / "checkpoints", ts)  # so that --resume works before the first periodic save
    if is_primary():
        (plan.out / "config.json").write_text(json.dumps(record, indent=2))
    return ts


def _buffer_episodes(plan: Plan, env: Any) -> int:
    """The model buffer's capacity: a resumed run's from its checkpoint (so that it restores
    on another device count too), a new run's fitted to the memory of its devices."""
    from domcur_jax import checkpoint
    from domcur_jax.train import buffer_capacity

    directory = plan.out / "checkpoints"
    saved = checkpoint.buffer_episodes(directory, checkpoint.latest_step(directory)) if plan.resume else None
    if saved is None:
        capacity, message = buffer_capacity(env, plan.train_config, plan.devices)
        if message:
            print(f"[domcur-jax] {message}")
        return capacity
    if (saved // 2) % plan.devices:
        raise UsageError(f"--resume {plan.out}: the checkpoint's model buffer holds {saved // 2} episode pairs, "
                         f"which do not split evenly over {plan.devices} devices; use --devices with a divisor "
                         f"of {saved // 2}")
    return saved


def _warmup_warning(plan: Plan) -> str | None:
    warmup = plan.train_config.model_warmup
    if plan.iterations > warmup or plan.train_config.method == "random":
        return None
    return (f"the policy never left the model-only warm-up ({plan.iterations} iterations <= model_warmup "
            f"{warmup}): the evaluation shows the untrained initial policy")


def _evaluate(plan: Plan, env: Any, collect: Callable, ts: Any, files: RunFiles, train_seconds: float,
              random_collect: Callable) -> dict:
    """Evaluate one run's policy on fresh episodes, beside the random collector on the same
    xi draws; writes summary.json, the figure and the learning curves."""
    import jax.numpy as jnp
    import numpy as np

    from domcur_jax import rewards
    from experiments import plots
    from experiments.summaries import SUMMARIES

    eval_key = evaluation_key(plan.seed)
    rollout = collect(ts, eval_key)
    c = plan.train_config
    terms = rewards.method(plan.method).reward_terms(
        rollout.eps_pre, rollout.eps_post, rollout.task_reward, rollout.control_cost, rollout.contact_cost,
        c.curiosity_lambda, c.control_cost_coef, c.contact_cost_coef)
    summary: dict[str, Any] = {
        "env": plan.env_name, "method": plan.method, "preset": plan.preset_name,
        "preset_description": plan.description,
        "seed": plan.seed, "iterations": plan.iterations, "train_seconds": round(train_seconds, 1),
        "eval_episodes": plan.eval_episodes,
        "nonfinite_episodes": int(ts.nonfinite_episodes),
        "final_metrics": files.metrics,
        "eval_mean_r_cur_per_step": float(np.mean(np.asarray(rollout.eps_pre - rollout.eps_post))),
        # xi of the episodes the figure draws (experiments.render replays the same ones)
        f"eval_xi_first{FIGURE_EPISODES}": np.asarray(rollout.xi[:FIGURE_EPISODES]).tolist(),
    }
    warning = _warmup_warning(plan)
    if warning:
        summary["warning"] = warning
    summary.update(SUMMARIES[plan.env_name](env, rollout))
    summary["eval_cost_shares"] = {k: float(v) for k, v in terms.cost_shares(jnp.ones_like(terms.signal)).items()}
    if plan.method != "random" and plan.env_name in KEY_FIGURES:
        key_figure = KEY_FIGURES[plan.env_name]
        baseline = SUMMARIES[plan.env_name](env, random_collect(ts, eval_key))
        summary[f"random_policy_{key_figure}"] = baseline[key_figure]
    if is_primary():
        figure_name, draw = plots.RUN_FIGURES[plan.env_name]
        keep_earlier_results(plan.out, [figure_name, plots.LEARNING_CURVES, "summary.json"])
        draw(env, rollout, plan.out / figure_name, count=FIGURE_EPISODES,
             title=f"{plan.env_name}: {plan.method} ({FIGURE_EPISODES} evaluation episodes)")
        plots.learning_curves(read_metrics(plan.out / "metrics.jsonl"), plan.out / plots.LEARNING_CURVES,
                              title=f"{plan.env_name}: {plan.method}, seed {plan.seed}")
        (plan.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def seeds_summary(env_name: str, summaries: list[dict]) -> dict:
    """The aggregate of several seeds' summaries: the env's key figure per seed, mean, min."""
    key = KEY_FIGURES[env_name]
    values = {str(s["seed"]): s[key] for s in summaries}
    first = summaries[0]
    aggregate = {
        "env": env_name, "method": first["method"], "preset": first["preset"], "iterations": first["iterations"],
        "seeds": [s["seed"] for s in summaries], "runs": [f"seed{s['seed']}" for s in summaries],
        "key_figure": key, "per_seed": values,
        "mean": sum(values.values()) / len(values), "min": min(values.values()),
        "train_seconds": max(s["train_seconds"] for s in summaries),
    }
    if "warning" in first:
        aggregate["warning"] = first["warning"]
    return aggregate


def _stop_message(plan: Plan | SeedsPlan, iteration: int, iterations: int) -> str:
    runs = plan.runs if isinstance(plan, SeedsPlan) else [plan]
    if runs[0].checkpoint_every == 0:
        return (f"stopped at iteration {iteration} of {iterations}; the run keeps no full checkpoints "
                f"(--checkpoint-every 0), so it cannot be continued")
    return f"stopped at iteration {iteration} of {iterations}; continue with: python -m experiments.run --resume {plan.out}"


def _train(trainer: Trainer, ts: Any, files: list[RunFiles], start: int, iterations: int,
           on_state: Callable[[Any], None] | None, stop: Any) -> tuple[Any, int]:
    """Iterations start+1..iterations, logged and checkpointed per run; returns the state
    and the last iteration done (< iterations when ``stop`` was requested: then every run
    was checkpointed there)."""
    import jax
    from tqdm import tqdm

    t0 = time.time()
    if start < iterations:
        print("[domcur-jax] compiling train_step (first call)...", flush=True)
    with tqdm(total=iterations, initial=start, desc="train", dynamic_ncols=True) as bar:
        for iteration in range(start + 1, iterations + 1):
            ts, raw = trainer.step(ts)
            if on_state is not None:
                on_state(ts)
            raw = jax.device_get(raw)
            states = trainer.split(ts, len(files))
            for f, m, s in zip(files, trainer.split(raw, len(files)), states):
                f.record(iteration, m, time.time() - t0)
                f.periodic_checkpoint(s, iteration)
            bar.set_postfix(model_loss=f"{files[0].metrics['model_loss']:.3f}",
                            r_cur=f"{files[0].metrics['r_cur']:.4f}",
                            ret=f"{files[0].metrics['episode_return']:.3g}")
            bar.update(1)
            if stop is not None and stop.requested and iteration < iterations:
                for f, s in zip(files, states):
                    f.save(s)
                    f.close()
                return ts, iteration
    return ts, iterations


def _nothing_to_do(plan: Plan | SeedsPlan) -> dict:
    """A finished run resumed without more iterations: say so, touch no file (but write a
    --seeds directory's aggregate if a stop before it left it out)."""
    iterations = (plan.runs[0] if isinstance(plan, SeedsPlan) else plan).iterations
    path = plan.out / "summary.json"
    if isinstance(plan, SeedsPlan) and not path.is_file() and is_primary():
        summaries = [json.loads((r.out / "summary.json").read_text()) for r in plan.runs]
        path.write_text(json.dumps(seeds_summary(plan.runs[0].env_name, summaries), indent=2))
        print(f"[domcur-jax] wrote the missing aggregate {path}")
    print(f"[domcur-jax] {plan.out}: finished ({iterations} iterations, evaluated); nothing to do. "
          f"To train longer: python -m experiments.run --resume {plan.out} --iterations N (N > {iterations})")
    return json.loads(path.read_text())


def execute(plan: Plan | SeedsPlan, warm_start: WarmStart | None = None,
            on_state: Callable[[Any], None] | None = None, stop: Any = None) -> dict:
    """Train, checkpoint, evaluate; returns the summary (also written to summary.json; for
    several seeds the aggregate, in the parent directory).

    ``warm_start`` replaces the fresh initial state (one new run only); ``on_state(ts)``
    sees the state after every train_step (it is donated to the next one: copy what you
    keep). When ``stop.requested`` turns true (experiments.cli.StopRequest) the run
    checkpoints after the current iteration and raises ``Stopped``."""
    import jax

    import envs
    from domcur_jax import compilation_cache, sharding
    from domcur_jax.train import make_train
    from experiments.cli import Stopped

    runs = plan.runs if isinstance(plan, SeedsPlan) else [plan]
    is_batch = isinstance(plan, SeedsPlan)
    if jax.process_count() > 1:  # every host has planned (checked the run directory) before any writes
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("domcur-jax: planned")
    if warm_start is not None and (is_batch or plan.resume):
        raise ValueError("warm_start is for one new run")
    if all(r.finished for r in runs):
        return _nothing_to_do(plan)
    first = runs[0]
    compilation_cache.enable()
    env = envs.make(first.env_name, **first.env_overrides)
    config = first.train_config
    seeds_text = f"seeds {' '.join(str(r.seed) for r in runs)}" if is_batch else f"seed {first.seed}"
    print(f"[domcur-jax] env={first.env_name} method={first.method} preset={first.preset_name} "
          f"backend={jax.default_backend()} devices={first.devices} {seeds_text}: {config.num_envs} parallel "
          f"episodes x {first.iterations} iterations (model-only warm-up: the first {config.model_warmup})")
    mesh = sharding.make_mesh(first.devices) if first.devices > 1 else None
    init_fn, train_step = make_train(env, config, buffer_episodes=_buffer_episodes(first, env), mesh=mesh)
    trainer = Trainer.build(init_fn, train_step, is_batch)
    fresh = trainer.split(trainer.init(seed_keys([r.seed for r in runs])), len(runs))
    if is_batch and is_primary():
        plan.out.mkdir(parents=True, exist_ok=True)
        (plan.out / SEEDS_FILE).write_text(json.dumps({"seeds": plan.seeds}, indent=2))
    starts = [_start_state(r, f, warm_start) for r, f in zip(runs, fresh)]
    begun = {int(s.iteration) for s in starts}
    if len(begun) > 1:
        raise UsageError(f"--resume {plan.out}: the seeds' checkpoints are at different iterations "
                         f"({', '.join(f'seed {r.seed}: {int(s.iteration)}' for r, s in zip(runs, starts))}); "
                         "resume the seed directories one by one")
    start = begun.pop()
    if first.resume:
        print(f"[domcur-jax] resuming at iteration {start} of {first.iterations}")
    files = [RunFiles(r, config.num_envs * env.episode_length, start) for r in runs]
    segment_start = time.time()
    ts, done = _train(trainer, trainer.join(starts), files, start, first.iterations, on_state, stop)
    if done < first.iterations:
        raise Stopped(_stop_message(plan, done, first.iterations))
    states = trainer.split(ts, len(runs))
    for f, s in zip(files, states):
        f.finish(s)
    segment_s = time.time() - segment_start

    eval_env = evaluation_env(env, first.eval_steps)
    # Whole on every device: the summaries read the episodes on the host (of every process).
    whole = None if mesh is None else jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    collect = evaluation_collect(eval_env, config, first.eval_episodes, out_shardings=whole)
    random_collect = evaluation_collect(eval_env, dataclasses.replace(config, method="random"), first.eval_episodes,
                                        out_shardings=whole)
    summaries = [_evaluate(r, eval_env, collect, s, f, f.wall_offset + segment_s, random_collect)
                 for r, s, f in zip(runs, states, files)]
    for summary in summaries:
        print(json.dumps({k: v for k, v in summary.items() if k != "final_metrics"}, indent=2))
        if "warning" in summary:
            print(f"[domcur-jax] warning: {summary['warning']}")
    if not is_batch:
        print(f"[domcur-jax] run directory: {first.out}")
        return summaries[0]
    aggregate = seeds_summary(first.env_name, summaries)
    if is_primary():
        keep_earlier_results(plan.out, ["summary.json"])
        (plan.out / "summary.json").write_text(json.dumps(aggregate, indent=2))
    print(json.dumps(aggregate, indent=2))
    print(f"[domcur-jax] run directories: {', '.join(str(r.out) for r in runs)}; aggregate: {plan.out / 'summary.json'}")
    return aggregate


def main(argv: list[str] | None = None) -> int:
    from domcur_jax import distributed
    from domcur_jax.checkpoint import CheckpointError  # a mismatched checkpoint: one clear line
    from experiments.cli import USAGE_ERROR, import_mjx_quietly

    try:  # before anything touches a device
        joined = distributed.initialize()
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return USAGE_ERROR
    if joined:
        print(f"[domcur-jax] multi-host run: {joined}")
    import_mjx_quietly()
    return run_main(build_parser(), plan_from_args, execute, argv, interruptible=True,
                    execute_errors=(CheckpointError, UsageError))


if __name__ == "__main__":
    sys.exit(main())
