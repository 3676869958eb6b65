"""A ``jax.profiler`` trace of our train_step, and where its device time goes.

    python -m benchmarks.profile_step [--env spots] [--num-envs 4096] [--preset auto]
                                      [--phase train_step] [--warmup 2] [--iterations 3]
                                      [--top 15] [--no-cache] --out DIR [--trace-dir DIR]
                                      [--filter parallel|stepwise] [--deterministic]

Builds ``make_train`` for the env at ``--num-envs`` (default: the preset's) and starts its
state at the first iteration of ``--phase`` (``train_step``: the PPO phase, after the warm-up
and the clip ramp; ``train_step_warmup``: iteration 0, the model-only warm-up). Compiles it
(trace+lower and XLA compile timed apart; ``--no-cache`` for a cold compile), runs
``--warmup`` iterations untraced, then traces ``--iterations`` more; every iteration is timed
to ``block_until_ready``. The trace (``*.xplane.pb`` for xprof/TensorBoard, the trace viewer's
``*.trace.json.gz``, which holds at most its first million events, and the same as
``perfetto_trace.json.gz`` for ui.perfetto.dev) goes to ``--trace-dir`` (default
``OUT/trace_<env>_<num_envs>``). ``OUT/profile_<env>_<num_envs>.json`` summarises it: compile
seconds, each iteration's seconds and their median, and the device time read from the whole
xplane (``device_time``): the timeline lines counted (a GPU's streams; on the CPU the threads
that run XLA's ops), their busy time and event count per iteration, busy time over the traced
wall time (summed over lines: above 1 where several run at once), and the ``--top`` ops by
own time (an event's time less that of the events nested in it). A GPU's tracer keeps a
bounded number of kernel events (a few million): trace one iteration of a long step.
``--filter stepwise`` builds the step with the model's belief filter run one transition at a
time (``kalman.filter_beliefs_stepwise``) instead of in parallel over time, to measure what
the parallel filter saves on the same card; ``--deterministic`` turns on XLA:GPU's
deterministic operations, to measure their cost. Both are in the summary and its file name.
"""
from __future__ import annotations

import dataclasses
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable, NamedTuple

import jax
import jax.numpy as jnp

import envs
from benchmarks import common, steps_per_sec
from domcur_jax import kalman
from domcur_jax.config import TrainConfig
from domcur_jax.train import make_train
from experiments import cli
from experiments.configs import presets

# The whole-sequence belief filters ``--filter`` chooses between (the same beliefs, tests/test_kalman.py).
FILTERS = {"parallel": kalman.filter_beliefs, "stepwise": kalman.filter_beliefs_stepwise}

# Timeline lines of a device plane that are not its streams (the profiler's xplane schema):
# its kernels grouped another way, launch statistics and counters.
DERIVED_LINES = ("Steps", "Sparse Core Steps", "Framework Name Scope", "Framework Ops", "TensorFlow Name Scope",
                 "TensorFlow Ops", "XLA Modules", "XLA Ops", "Async XLA Ops", "Launch Stats", "Source code",
                 "Host Offload Ops", "_counters_")


@dataclasses.dataclass(frozen=True)
class OpTime:
    """One op (kernel or XLA:CPU thunk) name's own time summed over the counted lines."""

    name: str
    total_ms: float
    count: int
    share: float  # of all counted time


class Event(NamedTuple):
    """A device event, as the summary needs it: its timeline line ("plane line"), name and times."""

    line: str
    name: str
    start_ns: float
    duration_ns: float


def phase_start(config: TrainConfig, phase: str) -> int:
    """The first iteration of ``phase`` (``steps_per_sec.TRAIN_PHASES``)."""
    return {"train_step_warmup": 0, "train_step": config.model_warmup + config.clip_ramp}[phase]


def device_events(planes: Iterable[Any]) -> list[Event]:
    """The device work among a profile's ``planes`` (``jax.profiler.ProfileData.planes``): on
    the device planes ("/device:..."), their streams' events (lines other than
    ``DERIVED_LINES``); without a device plane (the CPU backend), the events that XLA ran (an
    ``hlo_op`` stat) on the host's threads other than Python's."""
    planes = list(planes)
    device = [p for p in planes if p.name.startswith("/device:")]
    if device:
        return [Event(f"{p.name} {line.name}", e.name, e.start_ns, e.duration_ns)
                for p in device for line in p.lines if line.name not in DERIVED_LINES for e in line.events]
    return [Event(f"{p.name} {line.name}", e.name, e.start_ns, e.duration_ns)
            for p in planes if p.name.startswith("/host:") for line in p.lines if line.name != "python"
            for e in line.events if any(name == "hlo_op" for name, _ in e.stats)]


def self_times(events: list[Event]) -> list[float]:
    """Each event's own time: its duration less that of the events nested in it on its line
    (XLA:CPU's while and call thunks enclose their bodies' thunks; a GPU stream nests none)."""
    own = [e.duration_ns for e in events]
    end = [e.start_ns + e.duration_ns for e in events]
    lines: dict[str, list[int]] = defaultdict(list)
    for i, e in enumerate(events):
        lines[e.line].append(i)
    for indices in lines.values():
        enclosing: list[int] = []  # the events open at the current one's start, outermost first
        for i in sorted(indices, key=lambda j: (events[j].start_ns, -events[j].duration_ns)):
            while enclosing and end[enclosing[-1]] <= events[i].start_ns:
                enclosing.pop()
            if enclosing:
                own[enclosing[-1]] -= min(end[i], end[enclosing[-1]]) - events[i].start_ns
            enclosing.append(i)
    return own


def device_time(events: list[Event], iterations: int, traced_s: float, top: int) -> dict:
    """The summary's ``device_time`` of the device ``events`` of ``iterations`` iterations
    whose wall time summed to ``traced_s``: times are own times (``self_times``), so that
    they add up to the lines' busy time."""
    own = self_times(events)
    by_name: dict[str, list[float]] = defaultdict(list)
    by_line: dict[str, list[float]] = defaultdict(list)
    for e, t in zip(events, own):
        by_name[e.name].append(t)
        by_line[e.line].append(t)
    total_ns = sum(own)
    ops = sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:top]
    return {
        "lines": {line: {"events": len(d), "busy_ms": round(sum(d) / 1e6, 3)} for line, d in sorted(by_line.items())},
        "busy_s_per_iteration": total_ns / 1e9 / iterations,
        "events_per_iteration": len(events) / iterations,
        "busy_fraction": total_ns / 1e9 / traced_s if traced_s > 0 else None,
        "top_ops": [dataclasses.asdict(OpTime(name, round(sum(d) / 1e6, 3), len(d),
                                              round(sum(d) / total_ns, 4) if total_ns else 0.0))
                    for name, d in ops],
    }


def trace_files(trace_dir: Path) -> list[dict]:
    return [{"path": str(f.relative_to(trace_dir)), "bytes": f.stat().st_size}
            for f in sorted(trace_dir.rglob("*")) if f.is_file()]


def profile(env, config: TrainConfig, train: tuple, phase: str, warmup: int, iterations: int, trace_dir: Path,
            top: int) -> dict:
    """``train`` (``make_train(env, config)``) compiled, ``warmup`` iterations run and
    ``iterations`` more traced into ``trace_dir``: the summary (module docstring)."""
    init_fn, train_step = train
    ts = init_fn(jax.random.PRNGKey(0))
    first = phase_start(config, phase)
    ts = ts.replace(iteration=jnp.full_like(ts.iteration, first))
    compile_s, compiled = steps_per_sec.compile_time(train_step, ts)

    def timed(ts: Any) -> tuple[Any, float]:
        t0 = time.perf_counter()
        ts, metrics = compiled(ts)
        jax.block_until_ready((ts, metrics))
        return ts, time.perf_counter() - t0

    warm_s = []
    for _ in range(warmup):
        ts, seconds = timed(ts)
        warm_s.append(seconds)
    traced_s = []
    trace_dir.mkdir(parents=True, exist_ok=True)
    with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
        for i in range(iterations):
            with jax.profiler.StepTraceAnnotation("train_step", step_num=i):
                ts, seconds = timed(ts)
            traced_s.append(seconds)
    xplanes = sorted(trace_dir.rglob("*.xplane.pb"), key=lambda f: f.stat().st_mtime)
    if not xplanes:
        raise RuntimeError(f"jax.profiler wrote no .xplane.pb under {trace_dir}")
    median = statistics.median(traced_s)
    return {
        "num_envs": config.num_envs, "episode_length": env.episode_length, "phase": phase,
        "first_iteration": first, "compile": compile_s,
        "warm_iteration_s": warm_s, "iteration_s": traced_s, "iteration_s_median": median,
        "train_step_steps_per_s": config.num_envs * env.episode_length / median,
        "device_time": device_time(device_events(jax.profiler.ProfileData.from_file(str(xplanes[-1])).planes),
                                   iterations, sum(traced_s), top),
        "trace_dir": str(trace_dir), "trace_files": trace_files(trace_dir),
    }


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(prog="python -m benchmarks.profile_step", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="spots", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=cli.positive_int, help="default: the preset's num_envs")
    p.add_argument("--phase", default="train_step", choices=steps_per_sec.TRAIN_PHASES,
                   help="train_step: the PPO phase (default); train_step_warmup: the model-only warm-up")
    p.add_argument("--warmup", type=cli.non_negative_int, default=2, help="untraced iterations after the compile")
    p.add_argument("--iterations", type=cli.positive_int, default=3, help="traced iterations")
    p.add_argument("--top", type=cli.positive_int, default=15, help="ops to list by total device time")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache (a cold compile)")
    p.add_argument("--out", required=True, type=Path, help="folder of the summary JSON")
    p.add_argument("--trace-dir", type=Path, help="folder of the trace (default OUT/trace_<env>_<num_envs>)")
    p.add_argument("--filter", default="parallel", choices=FILTERS,
                   help="the model's whole-sequence belief filter: parallel over time (the library's, default) "
                        "or stepwise (one update per transition, the tests' reference), to time one against the other")
    p.add_argument("--deterministic", action="store_true", help="XLA:GPU's deterministic operations (its cost)")
    args = p.parse_args(argv)
    cli.prepare_backend(args.env, deterministic=args.deterministic)
    kalman.filter_beliefs = FILTERS[args.filter]  # read by BKF.filter_sequence at trace time
    preset, base, env = steps_per_sec.setup(args.env, args.preset, cache=not args.no_cache)
    num_envs = args.num_envs or base.num_envs
    try:
        config = steps_per_sec.sized(base, num_envs)
        train = make_train(env, config)  # refuses sizes the step cannot take
    except ValueError as e:
        p.error(f"--num-envs {num_envs}: {e}")
    if args.phase == "train_step_warmup" and args.warmup + args.iterations > config.model_warmup:
        p.error(f"--warmup + --iterations ({args.warmup + args.iterations}) run past the model-only warm-up "
                f"({config.model_warmup} iterations)")
    name = f"{args.env}_{num_envs}" + ("" if args.filter == "parallel" else f"_{args.filter}") \
        + ("_deterministic" if args.deterministic else "")
    trace_dir = args.trace_dir or args.out / f"trace_{name}"
    if trace_dir.exists() and any(trace_dir.iterdir()):
        p.error(f"--trace-dir {trace_dir} exists and is not empty; choose a new folder")
    summary = {"env": args.env, "preset": preset.name, **common.metadata(), "cache": not args.no_cache,
               "filter": args.filter, "deterministic": args.deterministic,
               "warmup": args.warmup, "iterations": args.iterations,
               **profile(env, config, train, args.phase, args.warmup, args.iterations, trace_dir, args.top)}
    path = common.write_json(args.out / f"profile_{name}.json", summary)
    d = summary["device_time"]
    print(f"{name} {args.phase}: compile {summary['compile']}, iteration {summary['iteration_s_median']:.4f} s "
          f"(median of {args.iterations}), device busy {d['busy_s_per_iteration']:.4f} s in "
          f"{d['events_per_iteration']:.0f} events per iteration; top: "
          + ", ".join(f"{op['name']} {op['share']:.0%}" for op in d["top_ops"][:5]), flush=True)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
