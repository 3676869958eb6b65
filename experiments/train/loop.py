"""Running a plan of ``experiments.run``: the start states, the training loop (metrics,
checkpoints, a stop on request), the final checkpoint and policy export, then each run's
summary (and a seed group's aggregate)."""
from __future__ import annotations

import dataclasses
import json
import time
from typing import TYPE_CHECKING, Callable

import jax
from jax.experimental import multihost_utils
from tqdm import tqdm

import envs
from domcur_jax import checkpoint, compilation_cache, sharding
from domcur_jax.distributed import is_primary
from domcur_jax.train import make_train
from experiments.cli import StopRequest, Stopped, UsageError, WriteFailed
from experiments.configs import presets
from experiments.run_dir import SEEDS_FILE
from experiments.train.files import ERROR_LOG, FailedWrite, RunFiles, keep_earlier_results, writing
from experiments.train.plan import RunPlan, SeedGroupPlan, runs_of
from experiments.train.seeds import SeedBatch, seed_keys
from experiments.train.start import WarmStart, buffer_episodes, start_state
from experiments.train.summary import evaluation_collect, evaluation_env, seeds_summary, summarise

if TYPE_CHECKING:
    from domcur_jax.train import TrainState


def _stop_message(plan: RunPlan | SeedGroupPlan, iteration: int, iterations: int) -> str:
    if runs_of(plan)[0].checkpoint_every == 0:
        return (f"stopped at iteration {iteration} of {iterations}; the run keeps no full checkpoints "
                f"(--checkpoint-every 0), so it cannot be continued")
    return f"stopped at iteration {iteration} of {iterations}; continue with: python -m experiments.run --resume {plan.out}"


def _write_failed_message(plan: RunPlan | SeedGroupPlan, failed: FailedWrite) -> str:
    """One line: what could not be written, where, why, what was kept and how to go on."""
    runs = runs_of(plan)
    run = next((r for r in runs if r.out == failed.path or r.out in failed.path.parents), runs[0])
    step, log = checkpoint.latest_step(run.out / "checkpoints"), run.out / ERROR_LOG
    if step is None:
        return f"{failed}; no full checkpoint was kept, so the run cannot be continued (traceback: {log})"
    return (f"{failed}; the last complete checkpoint is {run.out / 'checkpoints' / str(step)}; once there is room, "
            f"continue with: python -m experiments.run --resume {plan.out} (traceback: {log})")


def _train(batch: SeedBatch, ts: TrainState, files: list[RunFiles], start: int, iterations: int,
           on_state: Callable[[TrainState], None] | None, stop: StopRequest | None) -> tuple[TrainState, int]:
    """Iterations start+1..iterations, logged and checkpointed per run; returns the state
    and the last iteration done (< iterations when ``stop`` was requested: then every run
    was checkpointed there)."""
    t0 = time.time()
    if start < iterations:
        print("[domcur-jax] compiling train_step (first call)...", flush=True)
    with tqdm(total=iterations, initial=start, desc="train", dynamic_ncols=True) as bar:
        for iteration in range(start + 1, iterations + 1):
            ts, raw = batch.step(ts)
            if on_state is not None:
                on_state(ts)
            raw = jax.device_get(raw)
            for f, m in zip(files, batch.split_host(raw, len(files))):
                f.record(iteration, m, time.time() - t0)
            stopping = stop is not None and stop.requested and iteration < iterations
            # Each run's state is sliced out of the seed batch only when it is written.
            if stopping or files[0].checkpoint_due(iteration):
                for f, s in zip(files, batch.split(ts, len(files))):
                    f.save(s)
            bar.set_postfix(model_loss=f"{files[0].metrics['model_loss']:.3f}",
                            r_cur=f"{files[0].metrics['r_cur']:.4f}",
                            ret=f"{files[0].metrics['episode_return']:.3g}")
            bar.update(1)
            if stopping:
                for f in files:
                    f.close()
                return ts, iteration
    return ts, iterations


def _nothing_to_do(plan: RunPlan | SeedGroupPlan) -> dict:
    """A finished run resumed without more iterations: say so, touch no file (but write a
    --seeds directory's aggregate if a stop before it left it out)."""
    iterations = runs_of(plan)[0].iterations
    path = plan.out / "summary.json"
    if isinstance(plan, SeedGroupPlan) and not path.is_file() and is_primary():
        summaries = [json.loads((r.out / "summary.json").read_text()) for r in plan.runs]
        path.write_text(json.dumps(seeds_summary(plan.runs[0].env_name, summaries), indent=2))
        print(f"[domcur-jax] wrote the missing aggregate {path}")
    print(f"[domcur-jax] {plan.out}: finished ({iterations} iterations, evaluated); nothing to do. "
          f"To train longer: python -m experiments.run --resume {plan.out} --iterations N (N > {iterations})")
    return json.loads(path.read_text())


def execute(plan: RunPlan | SeedGroupPlan, warm_start: WarmStart | None = None,
            on_state: Callable[[TrainState], None] | None = None, stop: StopRequest | None = None) -> dict:
    """Train, checkpoint, evaluate; returns the summary (also written to summary.json; for
    several seeds the aggregate, in the parent directory).

    A file that cannot be written (disk full, quota, permissions) raises ``WriteFailed``
    with one line saying what, where, why, the last complete checkpoint and the resume
    command (the traceback goes to the run directory's write_error.log).

    ``warm_start`` replaces the fresh initial state (one new run only); ``on_state(ts)``
    sees the state after every train_step (it is donated to the next one: copy what you
    keep). When ``stop.requested`` turns true (experiments.cli.StopRequest) the run
    checkpoints after the current iteration and raises ``Stopped``."""
    try:
        return _execute(plan, warm_start, on_state, stop)
    except FailedWrite as failed:
        raise WriteFailed(_write_failed_message(plan, failed)) from failed


def _execute(plan: RunPlan | SeedGroupPlan, warm_start: WarmStart | None,
             on_state: Callable[[TrainState], None] | None, stop: StopRequest | None) -> dict:
    """``execute`` before a failed write is put in words: check, train, evaluate, report."""
    runs = runs_of(plan)
    is_batch = isinstance(plan, SeedGroupPlan)
    if jax.process_count() > 1:  # every host has planned (checked the run directory) before any writes
        multihost_utils.sync_global_devices("domcur-jax: planned")
    if warm_start is not None and (is_batch or plan.resume):
        raise ValueError("warm_start is for one new run")
    if all(r.finished for r in runs):
        return _nothing_to_do(plan)
    first = runs[0]
    compilation_cache.enable()
    env = envs.make(first.env_name, **first.env_overrides)
    _announce(runs, is_batch)
    mesh = sharding.make_mesh(first.devices) if first.devices > 1 else None
    batch, starts = _start_states(plan, env, mesh, warm_start)
    start = _common_start(plan, starts)
    if first.resume:
        print(f"[domcur-jax] resuming at iteration {start} of {first.iterations}")
    states, files, segment_s = _train_segment(plan, env, batch, starts, start, on_state, stop)
    return _report(plan, _summarise_runs(runs, env, mesh, states, files, segment_s))


def _announce(runs: list[RunPlan], is_batch: bool) -> None:
    """The first lines of a run: env, method, preset, devices, seeds and sizes, then the preset's note."""
    first, config = runs[0], runs[0].train_config
    seeds_text = f"seeds {' '.join(str(r.seed) for r in runs)}" if is_batch else f"seed {first.seed}"
    print(f"[domcur-jax] env={first.env_name} method={first.method} preset={first.preset_name} "
          f"backend={jax.default_backend()} devices={first.devices} {seeds_text}: {config.num_envs} parallel "
          f"episodes x {first.iterations} iterations (model-only warm-up: the first {config.model_warmup})")
    print(f"[domcur-jax] {presets.start_note(first.preset_name, first.measured, jax.default_backend())}")


def _start_states(plan: RunPlan | SeedGroupPlan, env: envs.Env, mesh: jax.sharding.Mesh | None,
                  warm_start: WarmStart | None) -> tuple[SeedBatch, list[TrainState]]:
    """The seeds' batched train_step and each run's start state (fresh, warm-started or resumed);
    a --seeds directory gets its seed list first."""
    runs = runs_of(plan)
    first, is_batch = runs[0], isinstance(plan, SeedGroupPlan)
    init_fn, train_step = make_train(env, first.train_config, buffer_episodes=buffer_episodes(first, env), mesh=mesh)
    batch = SeedBatch.build(init_fn, train_step, is_batch)
    fresh = batch.split(batch.init(seed_keys([r.seed for r in runs])), len(runs))
    if is_batch and is_primary():
        plan.out.mkdir(parents=True, exist_ok=True)
        (plan.out / SEEDS_FILE).write_text(json.dumps({"seeds": plan.seeds}, indent=2))
    return batch, [start_state(r, f, warm_start) for r, f in zip(runs, fresh)]


def _common_start(plan: RunPlan | SeedGroupPlan, starts: list[TrainState]) -> int:
    """The iteration every run starts from; seeds checkpointed at different ones are refused."""
    begun = {int(s.iteration) for s in starts}
    if len(begun) > 1:
        raise UsageError(f"--resume {plan.out}: the seeds' checkpoints are at different iterations "
                         f"({', '.join(f'seed {r.seed}: {int(s.iteration)}' for r, s in zip(runs_of(plan), starts))}); "
                         "resume the seed directories one by one")
    return begun.pop()


def _train_segment(plan: RunPlan | SeedGroupPlan, env: envs.Env, batch: SeedBatch, starts: list[TrainState],
                   start: int, on_state: Callable[[TrainState], None] | None,
                   stop: StopRequest | None) -> tuple[list[TrainState], list[RunFiles], float]:
    """Train every run from ``start`` to the last iteration, then write its final checkpoint and policy;
    returns (final states, the runs' files, this segment's seconds). A stop request raises ``Stopped``."""
    runs = runs_of(plan)
    first = runs[0]
    files = [RunFiles(r, first.train_config.num_envs * env.episode_length, start) for r in runs]
    segment_start = time.time()
    ts, done = _train(batch, batch.join(starts), files, start, first.iterations, on_state, stop)
    if done < first.iterations:
        raise Stopped(_stop_message(plan, done, first.iterations))
    states = batch.split(ts, len(runs))
    for f, s in zip(files, states):
        f.finish(s)
    return states, files, time.time() - segment_start


def _summarise_runs(runs: list[RunPlan], env: envs.Env, mesh: jax.sharding.Mesh | None, states: list[TrainState],
                    files: list[RunFiles], segment_s: float) -> list[dict]:
    """Each run's summary and figures, from evaluation episodes of its policy and of random actions."""
    first, config = runs[0], runs[0].train_config
    eval_env = evaluation_env(env, first.eval_steps)
    # Whole on every device: the summaries read the episodes on the host (of every process).
    whole = None if mesh is None else jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    collect = evaluation_collect(eval_env, config, first.eval_episodes, out_shardings=whole)
    random_collect = evaluation_collect(eval_env, dataclasses.replace(config, method="random"), first.eval_episodes,
                                        out_shardings=whole)
    summaries = []
    for r, s, f in zip(runs, states, files):
        with writing("the summary and figures", r.out, f.error_log):
            summaries.append(summarise(r, eval_env, collect, s, f, f.wall_offset + segment_s, random_collect))
    return summaries


def _report(plan: RunPlan | SeedGroupPlan, summaries: list[dict]) -> dict:
    """Print each run's summary (and warning); for several seeds write and print the aggregate.
    Returns the one run's summary, or the aggregate."""
    runs = runs_of(plan)
    for summary in summaries:
        print(json.dumps({k: v for k, v in summary.items() if k != "final_metrics"}, indent=2))
        if "warning" in summary:
            print(f"[domcur-jax] warning: {summary['warning']}")
    if not isinstance(plan, SeedGroupPlan):
        print(f"[domcur-jax] run directory: {runs[0].out}")
        return summaries[0]
    aggregate = seeds_summary(runs[0].env_name, summaries)
    if is_primary():
        keep_earlier_results(plan.out, ["summary.json"])
        (plan.out / "summary.json").write_text(json.dumps(aggregate, indent=2))
    print(json.dumps(aggregate, indent=2))
    print(f"[domcur-jax] run directories: {', '.join(str(r.out) for r in runs)}; aggregate: {plan.out / 'summary.json'}")
    return aggregate
