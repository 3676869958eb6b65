"""The GPU measurements a release needs, as steps that each fit a time budget.

    python scripts/gpu_session.py RESULTS_DIR [--seconds 570] [--steps NAME ...] [--policies DIR] [--smoke]

Runs the steps below in this order, each only if the time it is expected to need is still
left of ``--seconds``, and packs what each step wrote into ``RESULTS_DIR/<step>.tar.gz`` as soon as
it ends (small JSON, figures and lean policy exports; never full checkpoints):

  findbox_train  the findbox gpu preset for seeds 0-3 as one vmapped train_step with
                 --deterministic (lean run directories), then findbox_seeds_gpu.json's rows ("run": 1)
  findbox_repeat the same command again into a new folder: rows with "run": 2, to compare
  findbox_eval   Tables I and II of findbox, evaluation seed 0, 4000 episodes per collector, on
                 seed 0's domain-curiosity policy, from this session's findbox_train or from
                 ``--policies`` (an unpacked findbox_train)
  findbox_eval_second
                 the same evaluation's seed 1 (``--first-seed 1``): one seed is what fits one
                 command; ``benchmarks.spots_tables A/results.json B/results.json`` joins them
  findbox_identifier_data
                 benchmarks.findbox_table1_split of domain curiosity's data on the same policy
                 with 4000 and 8000 episodes: whether the Table I identifier, which reads half of
                 what the contact points hold at 2000 episodes, reads more with more episodes,
                 and with the nominal-model residual among its inputs
  peers          benchmarks.peers: findbox at 2048 envs, spots at 4096 and 16384; Brax's PPO
                 with episode-length unrolls and with 10-step unrolls at the same gradient work
  profile        benchmarks.profile_step: a jax.profiler trace of the train_step (PPO phase,
                 cold compile) of spots at 4096 envs (3 iterations) and findbox at 2048 (1),
                 each with the parallel and the stepwise belief filter (what the parallel one
                 saves), and spots with --deterministic (its cost): each summary JSON (compile,
                 iteration seconds, top ops by device time), and each perfetto trace of at most
                 6 MiB (larger traces stay under --work)
  findbox_grid   benchmarks.seed_sweep of findbox over benchmarks/variants/findbox_gpu_rule.json,
                 4 seeds of each variant in one vmapped train_step, --deterministic
  spots_grid     the same for spots over benchmarks/variants/spots_gpu_rule.json
                 (``--variants FILE`` replaces both grids' files, ``--variant K`` keeps only its
                 K-th entry, for a file whose variants take a command each; ``--parallel-variants`` trains
                 each variant in its own process at the same time, each process given an equal
                 share of the GPU's memory: at these sizes one process leaves the card mostly idle;
                 ``--together`` trains every variant x seed in one vmapped train_step instead, for
                 variants that differ only in settings domcur_jax.grid can trace)
  fetchslide_train_domain_curiosity, fetchslide_train_curiosity, fetchslide_train_task
                 the fetchslide gpu preset's policy of each learned collector, one step each
                 (seed 0; lean policy exports, the run's puck_paths.png; run directories under --work)
  fetchslide     the fetchslide Tables I and II over 2 evaluation seeds on those three policies
                 (--runs), with the error-versus-samples figures; the collected episodes stay
                 under --work, only tables, JSON and figures come back
  spots          the spots gpu preset, end to end
  findbox_probe  benchmarks.findbox_model_probe at its gpu size, the preset's model and the pair loss
  env_throughput benchmarks.steps_per_sec: env-only rollouts of findbox and fetchslide at
                 256, 1024, 4096 and 16384 envs

``--steps`` picks a subset (default: all, in this order). Every command's output goes to
``RESULTS_DIR/<step>/log.txt``; ``RESULTS_DIR/session.json`` says what ran, for how long, with
which exit codes, and what was skipped. ``--smoke`` runs the same commands at the smallest
sizes (``SMOKE``), which a CPU finishes in minutes: a check of the script, not a measurement.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from collections.abc import Iterable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


FETCHSLIDE_METHODS = ("domain_curiosity", "curiosity", "task")  # the learned collectors of its tables
FETCHSLIDE_TRAIN_STEPS = tuple(f"fetchslide_train_{m}" for m in FETCHSLIDE_METHODS)


@dataclasses.dataclass(frozen=True)
class Sizes:
    """The size arguments of every step's commands, and the seconds each step is expected to
    take (compiles included; a step starts only if this much of ``--seconds`` is left)."""

    expected_s: dict[str, float]
    seeds: tuple[str, ...]  # findbox_train's seeds, trained as one vmapped train_step
    findbox_train: tuple[str, ...]
    findbox_eval: tuple[str, ...]
    identifier_data: tuple[str, ...]  # findbox_identifier_data's split size arguments
    identifier_episodes: tuple[str, ...]  # its episode counts, one split each
    peers_findbox: tuple[str, ...]
    peers_spots: tuple[str, ...]
    profile_spots: tuple[str, ...]
    profile_findbox: tuple[str, ...]
    grid: tuple[str, ...]  # seed_sweep's size arguments
    grid_variants: str  # its variants file in benchmarks/variants/ ("{env}" is the env's name)
    fetchslide_train: tuple[str, ...]
    fetchslide: tuple[str, ...]
    spots: tuple[str, ...]
    findbox_probe: tuple[str, ...]
    env_num_envs: tuple[str, ...]  # env_throughput's num_envs
    env_repeats: str


@dataclasses.dataclass(frozen=True)
class Context:
    """What every step reads besides its output folder and the time left."""

    sizes: Sizes
    work: Path  # run directories too large to bring back (``--work``)
    policies: Path | None = None  # findbox_eval's and findbox_identifier_data's: an earlier findbox_train 'runs' folder
    variants: Path | None = None  # the grids' variants file, instead of ``Sizes.grid_variants``
    parallel_variants: bool = False  # the grids: one seed_sweep process per variant, all at once
    variant: int | None = None  # the grids: only this entry of the variants file
    together: bool = False  # the grids: every variant x seed in one vmapped train_step

    @property
    def findbox_runs(self) -> Path:
        return self.work / "findbox-seeds"


GPU = Sizes(
    expected_s={"findbox_train": 480, "findbox_repeat": 480, "findbox_eval": 480, "findbox_eval_second": 480, "findbox_identifier_data": 540, "peers": 420, "profile": 420,
                "findbox_grid": 460, "spots_grid": 540, **dict.fromkeys(FETCHSLIDE_TRAIN_STEPS, 480), "fetchslide": 540, "spots": 480, "findbox_probe": 240,
                "env_throughput": 280},  # on one H100 or H200

    seeds=("0", "1", "2", "3"),
    findbox_train=("--preset", "gpu"),
    # 4000 episodes: the identifier still gained from 2000 to 4000 (docs/tuning.md#findbox); one seed per command
    findbox_eval=("--preset", "gpu", "--seeds", "1", "--episodes", "4000", "--evaluator-steps", "2000"),
    # A 1 cm grid: the fits' per-episode error hardly moves with it, and it is 4x faster than 5 mm.
    identifier_data=("--preset", "gpu", "--identifier-steps", "1500", "--resolution", "0.01",
                     "--identifier-inputs", "transitions", "residual"),
    identifier_episodes=("4000", "8000"),
    peers_findbox=("--num-envs", "2048"),
    peers_spots=("--num-envs", "4096", "16384"),
    profile_spots=("--num-envs", "4096", "--warmup", "2", "--iterations", "3"),
    profile_findbox=("--num-envs", "2048", "--warmup", "1", "--iterations", "1"),  # a GPU tracer keeps a few M kernels
    grid=("--preset", "cpu", "--seeds", "4"),
    grid_variants="{env}_gpu_rule.json",
    fetchslide_train=("--preset", "gpu"),
    fetchslide=("--preset", "gpu", "--seeds", "2"),
    spots=("--preset", "gpu"),
    findbox_probe=("--size", "gpu"),
    env_num_envs=("256", "1024", "4096", "16384"),
    env_repeats="2",
)
SMOKE = Sizes(
    expected_s=dict.fromkeys(GPU.expected_s, 0.0),
    seeds=("0", "1"),
    findbox_train=("--preset", "cpu", "--iterations", "2", "--num-envs", "4", "--eval-episodes", "2",
                   "--eval-steps", "5"),
    findbox_eval=("--preset", "cpu", "--seeds", "1", "--episodes", "10", "--evaluator-steps", "2", "--episode-length", "20"),
    identifier_data=("--preset", "cpu", "--identifier-steps", "2", "--episode-length", "20", "--resolution", "0.05"),
    identifier_episodes=("8", "10"),
    peers_findbox=("--preset", "cpu", "--num-envs", "4", "--quick"),
    peers_spots=("--preset", "cpu", "--num-envs", "8", "--quick"),
    profile_spots=("--preset", "cpu", "--num-envs", "8", "--warmup", "1", "--iterations", "2"),
    profile_findbox=("--preset", "cpu", "--num-envs", "4", "--warmup", "0", "--iterations", "1"),
    grid=("--preset", "cpu", "--seeds", "2", "--iterations", "2", "--eval-episodes", "2"),
    grid_variants="smoke.json",
    fetchslide_train=("--preset", "cpu", "--iterations", "2", "--num-envs", "4", "--eval-episodes", "2"),
    fetchslide=("--preset", "cpu", "--seeds", "1", "--episodes", "10", "--evaluator-steps", "2",
                "--train-iterations", "2", "--train-num-envs", "4"),
    spots=("--preset", "cpu", "--iterations", "2", "--num-envs", "8", "--eval-episodes", "6"),
    findbox_probe=("--pairs", "3", "--steps", "20", "--updates", "2"),
    env_num_envs=("4",),
    env_repeats="1",
)


def run(command: list[str], log: Path, timeout: float) -> int:
    """``command`` in the repo root with its output appended to ``log``; its exit code (124 on
    timeout), also appended to ``log``'s folder's ``exit_codes``."""
    code = _run(command, log, timeout)
    with (log.parent / "exit_codes").open("a") as codes:
        codes.write(f"{code} {' '.join(command[1:])}\n")
    return code


def _run(command: list[str], log: Path, timeout: float) -> int:
    with log.open("a") as out:
        out.write(f"$ {' '.join(command)}\n")
        out.flush()
        try:
            return subprocess.run(command, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            out.write(f"[session] timed out after {timeout:.0f} s\n")
            return 124


def python(*args: str) -> list[str]:
    return [sys.executable, *args]


def copy_run_files(runs: Path, dest: Path) -> None:
    """Everything small of a --seeds run directory: configs, metrics, summaries, figures, policies."""
    for path in runs.rglob("*"):
        if path.is_file() and "checkpoints" not in path.parts and "events.out" not in path.name:
            target = dest / path.relative_to(runs)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)


def findbox_train(out: Path, left: float, ctx: Context, run_number: int = 1) -> None:
    log = out / "log.txt"
    runs = ctx.findbox_runs if run_number == 1 else ctx.work / f"findbox-seeds-run{run_number}"  # findbox_eval reads both
    started = time.time()
    run(python("-m", "experiments.run", "--env", "findbox", *ctx.sizes.findbox_train, "--seeds", *ctx.sizes.seeds,
               "--deterministic", "--checkpoint-every", "0", "--out", str(runs)), log, left - 30)
    copy_run_files(runs, out / "runs")
    run(python("-m", "benchmarks.findbox_seeds", str(runs), "--train-seconds", f"{time.time() - started:.0f}",
               "--run", str(run_number), "--json", str(out / "findbox_seeds_gpu.json")), log, 60)


def findbox_repeat(out: Path, left: float, ctx: Context) -> None:
    findbox_train(out, left, ctx, run_number=2)


def findbox_seed0(out: Path, ctx: Context) -> Path | None:
    """Seed 0's findbox run directory: this session's findbox_train, else its findbox_repeat,
    else ``--policies``; None (and the step's log says so) when there is none."""
    trained = (ctx.findbox_runs, ctx.work / "findbox-seeds-run2")
    runs = next((r for r in trained if (r / "seed0" / "config.json").is_file()), ctx.policies)
    if runs is None or not (runs / "seed0" / "config.json").is_file():
        (out / "log.txt").write_text("[session] no findbox policies: run findbox_train first or pass --policies\n")
        return None
    return runs / "seed0"


def findbox_eval(first_seed: int):
    """A step: Tables I and II on seed 0's policy, evaluation seeds from ``first_seed``."""

    def step(out: Path, left: float, ctx: Context) -> None:
        seed0 = findbox_seed0(out, ctx)
        if seed0 is not None:
            run(python("-m", "experiments.evaluate", "--env", "findbox", *ctx.sizes.findbox_eval, "--runs", str(seed0),
                       "--first-seed", str(first_seed),
                       "--collectors", "random", "random_reach", "domain_curiosity", "box_reach",
                       "--out", str(out / "evaluation")), out / "log.txt", left - 20)

    return step


def findbox_identifier_data(out: Path, left: float, ctx: Context) -> None:
    """Table I split of seed 0's domain-curiosity data at each of the episode counts, smallest first
    (each given the time left in proportion to its count)."""
    seed0 = findbox_seed0(out, ctx)
    if seed0 is None:
        return
    deadline = time.time() + left - 20
    counts = [int(n) for n in ctx.sizes.identifier_episodes]
    for i, n in enumerate(counts):
        share = n / sum(counts[i:])
        run(python("-m", "benchmarks.findbox_table1_split", "--runs", str(seed0), "--collectors", "domain_curiosity",
                   "--episodes", str(n), *ctx.sizes.identifier_data, "--out", str(out / f"split_{n}_episodes.json")),
            out / "log.txt", share * (deadline - time.time()))


def peers(out: Path, left: float, ctx: Context) -> None:
    sizes = ctx.sizes
    log = out / "log.txt"
    deadline = time.time() + left
    run(python("-m", "benchmarks.peers", "--env", "findbox", *sizes.peers_findbox, "--out", str(out)), log,
        0.55 * left)
    run(python("-m", "benchmarks.peers", "--env", "spots", *sizes.peers_spots, "--out", str(out / "spots")), log,
        deadline - time.time() - 10)


# A profiled env's perfetto trace comes back only this small (the step's archive must stay a
# file small enough to copy back); the summary JSON always does.
PACKED_TRACE_BYTES = 6 * 2**20


PROFILE_VARIANTS = {"spots": ((), ("--filter", "stepwise"), ("--deterministic",)),
                    "findbox": ((), ("--filter", "stepwise"))}


def profile(out: Path, left: float, ctx: Context) -> None:
    sizes = ctx.sizes
    log = out / "log.txt"
    deadline = time.time() + left
    jobs = [(env_name, args, variant) for env_name, args in (("spots", sizes.profile_spots), ("findbox", sizes.profile_findbox))
            for variant in PROFILE_VARIANTS[env_name]]
    for i, (env_name, args, variant) in enumerate(jobs):
        trace_dir = ctx.work / "profile" / f"{env_name}{i}"
        run(python("-m", "benchmarks.profile_step", "--env", env_name, *args, *variant, "--no-cache", "--out", str(out),
                   "--trace-dir", str(trace_dir)), log, (deadline - time.time() - 10) / (len(jobs) - i))
        copy_small(trace_dir.rglob("perfetto_trace.json.gz"), out / f"trace_{env_name}{i}", PACKED_TRACE_BYTES, log)


def grid(env_name: str):
    """A step: ``benchmarks.seed_sweep`` of ``env_name`` over its variants file (``Context.variants``
    or ``Sizes.grid_variants``), in one process or one process per variant."""

    def step(out: Path, left: float, ctx: Context) -> None:
        variants = ctx.variants or REPO / "benchmarks" / "variants" / ctx.sizes.grid_variants.format(env=env_name)
        sweep = python("-m", "benchmarks.seed_sweep", "--env", env_name, *ctx.sizes.grid, "--deterministic",
                       *(["--together"] if ctx.together else []))
        if ctx.variant is not None:
            variants = out / f"variant{ctx.variant}.json"
            variants.write_text(json.dumps([json.loads(ctx.variants.read_text())[ctx.variant]]))
        if not ctx.parallel_variants:
            run([*sweep, "--variants", str(variants), "--time-budget", f"{0.5 * left:.0f}",
                 "--json", str(out / f"{env_name}_grid.jsonl")], out / "log.txt", left - 20)
            return
        entries = json.loads(variants.read_text())
        commands = []
        for i, entry in enumerate(entries):
            one = out / f"variant{i}.json"
            one.write_text(json.dumps([entry]))
            commands.append([*sweep, "--variants", str(one), "--json", str(out / f"{env_name}_grid{i}.jsonl")])
        run_at_once(commands, out, left - 20)

    return step


def run_at_once(commands: list[list[str]], out: Path, timeout: float) -> None:
    """``commands`` at once, each with its own log ``out/log<i>.txt`` and an equal share of the
    GPU's memory; each one's exit code (124 if still running after ``timeout``) into ``exit_codes``."""
    env = {**os.environ, "XLA_PYTHON_CLIENT_MEM_FRACTION": f"{0.9 / len(commands):.2f}"}
    logs = [(out / f"log{i}.txt").open("a") for i in range(len(commands))]
    procs = []
    for command, log in zip(commands, logs):
        log.write(f"$ {' '.join(command)}\n")
        log.flush()
        procs.append(subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, env=env))
    deadline = time.time() + timeout
    codes = []
    for proc in procs:
        try:
            codes.append(proc.wait(timeout=max(deadline - time.time(), 1)))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            codes.append(124)
    for log in logs:
        log.close()
    with (out / "exit_codes").open("a") as exit_codes:
        for code, command in zip(codes, commands):
            exit_codes.write(f"{code} {' '.join(command[1:])}\n")


def copy_small(files: Iterable[Path], dest: Path, max_bytes: int, log: Path) -> None:
    """Each of ``files`` of at most ``max_bytes`` into ``dest``; a line in ``log`` for each larger one."""
    for path in files:
        size = path.stat().st_size
        if size <= max_bytes:
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest / path.name)
        else:
            with log.open("a") as out:
                out.write(f"[session] {path} ({size / 2**20:.1f} MiB) stays on the machine: over "
                          f"{max_bytes / 2**20:.0f} MiB\n")


def fetchslide_train(method: str):
    """A step: the fetchslide gpu preset's ``method`` policy, lean, into ``--work``."""

    def step(out: Path, left: float, ctx: Context) -> None:
        runs = ctx.work / f"fetchslide-{method}"
        run(python("-m", "experiments.run", "--env", "fetchslide", *ctx.sizes.fetchslide_train, "--method", method,
                   "--checkpoint-every", "0", "--out", str(runs)), out / "log.txt", left - 20)
        copy_run_files(runs, out / method)

    return step


def fetchslide(out: Path, left: float, ctx: Context) -> None:
    """Tables I and II on this session's fetchslide_train policies (all three, or it does not start)."""
    runs = [ctx.work / f"fetchslide-{method}" for method in FETCHSLIDE_METHODS]
    if not all((r / "policy").is_dir() for r in runs):
        (out / "log.txt").write_text("[session] no fetchslide policies: run fetchslide_train first\n")
        return
    evaluation = ctx.work / "fetchslide-evaluation"
    run(python("-m", "experiments.evaluate", "--env", "fetchslide", *ctx.sizes.fetchslide,
               "--runs", *map(str, runs), "--out", str(evaluation)), out / "log.txt", left - 20)
    for path in evaluation.glob("*"):
        if path.is_file() and path.suffix in (".json", ".md", ".csv", ".png"):
            shutil.copy2(path, out / path.name)


def spots(out: Path, left: float, ctx: Context) -> None:
    run(python("-m", "experiments.run", "--env", "spots", *ctx.sizes.spots, "--checkpoint-every", "0",
               "--out", str(ctx.work / "spots")), out / "log.txt", left - 20)
    copy_run_files(ctx.work / "spots", out / "run")


def findbox_probe(out: Path, left: float, ctx: Context) -> None:
    sizes = ctx.sizes
    log = out / "log.txt"
    deadline = time.time() + left
    run(python("-m", "benchmarks.findbox_model_probe", *sizes.findbox_probe, "--json", str(out / "probe_preset.json")),
        log, 0.6 * left)
    run(python("-m", "benchmarks.findbox_model_probe", *sizes.findbox_probe, "--context", "pair", "--target", "delta",
               "--json", str(out / "probe_pair_delta.json")), log, deadline - time.time() - 10)


def env_throughput(out: Path, left: float, ctx: Context) -> None:
    sizes = ctx.sizes
    log = out / "log.txt"
    deadline = time.time() + left
    for env_name, share in (("findbox", 0.55 * left), ("fetchslide", None)):
        run(python("-m", "benchmarks.steps_per_sec", "--env", env_name, "--parts", "env",
                   "--num-envs", *sizes.env_num_envs, "--repeats", sizes.env_repeats,
                   "--json", str(out / f"{env_name}_env.json")), log, share or deadline - time.time() - 10)


STEPS = {"findbox_train": findbox_train, "findbox_repeat": findbox_repeat, "findbox_eval": findbox_eval(0),
         "findbox_eval_second": findbox_eval(1),
         "findbox_identifier_data": findbox_identifier_data,
         "peers": peers, "profile": profile, "findbox_grid": grid("findbox"), "spots_grid": grid("spots"),
         **{f"fetchslide_train_{m}": fetchslide_train(m) for m in FETCHSLIDE_METHODS}, "fetchslide": fetchslide,
         "spots": spots, "findbox_probe": findbox_probe, "env_throughput": env_throughput}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python scripts/gpu_session.py", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="folder for the packed results (created)")
    p.add_argument("--seconds", type=float, default=570.0, help="time budget of the whole session (default 570)")
    p.add_argument("--steps", nargs="+", choices=list(STEPS), default=list(STEPS), help="steps to run, in order")
    p.add_argument("--policies", type=Path,
                   help="findbox_eval(_second), findbox_identifier_data: a findbox_train 'runs' folder from an earlier session")
    p.add_argument("--variants", type=Path, help="findbox_grid / spots_grid: this variants file instead of the env's")
    p.add_argument("--variant", type=int, metavar="K",
                   help="findbox_grid / spots_grid: only the K-th entry (from 0) of the --variants file")
    p.add_argument("--parallel-variants", action="store_true",
                   help="findbox_grid / spots_grid: one process per variant, all at once")
    p.add_argument("--together", action="store_true",
                   help="findbox_grid / spots_grid: every variant x seed in one vmapped train_step "
                        "(seed_sweep --together: variants differing only in traced settings)")
    p.add_argument("--smoke", action="store_true", help="the smallest sizes (a CPU check of the script)")
    p.add_argument("--work", type=Path, default=Path("runs/gpu-session"),
                   help="new folder for the run directories, which stay on the machine (default runs/gpu-session)")
    args = p.parse_args(argv)
    if args.variant is not None:
        if args.variants is None:
            p.error("--variant needs --variants: the file whose entry it picks")
        count = len(json.loads(args.variants.read_text()))
        if not 0 <= args.variant < count:
            p.error(f"--variant must be 0 .. {count - 1} for {args.variants} ({count} variants), got {args.variant}")
    if args.together and args.parallel_variants:
        p.error("--together trains the variants in one process, --parallel-variants in one each: choose one")
    if args.work.exists() and any(args.work.iterdir()):
        p.error(f"--work {args.work} exists and is not empty; choose a new folder")
    ctx = Context(sizes=SMOKE if args.smoke else GPU, work=args.work.resolve(),
                  policies=args.policies.resolve() if args.policies else None,
                  variants=args.variants.resolve() if args.variants else None,
                  parallel_variants=args.parallel_variants, variant=args.variant, together=args.together)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    record = {"steps": [], "skipped": []}
    for name in [s for s in STEPS if s in args.steps]:
        left = args.seconds - (time.time() - started)
        if left < ctx.sizes.expected_s[name]:
            record["skipped"].append({"step": name, "left_s": round(left), "needs_s": ctx.sizes.expected_s[name]})
            continue
        step_out = out / name
        step_out.mkdir(exist_ok=True)
        step_started = time.time()
        STEPS[name](step_out, left, ctx)
        codes = [int(line.split()[0]) for line in (step_out / "exit_codes").read_text().splitlines()] \
            if (step_out / "exit_codes").is_file() else []
        with tarfile.open(out / f"{name}.tar.gz", "w:gz") as tar:
            tar.add(step_out, arcname=name)
        shutil.rmtree(step_out)
        record["steps"].append({"step": name, "seconds": round(time.time() - step_started), "exit_codes": codes})
        (out / "session.json").write_text(json.dumps(record, indent=1))
        print(f"[session] {name} done in {time.time() - step_started:.0f} s", flush=True)
    (out / "session.json").write_text(json.dumps(record, indent=1))
    print(json.dumps(record))
    return 0 if all(code == 0 for step in record["steps"] for code in step["exit_codes"]) else 1


if __name__ == "__main__":
    sys.exit(main())
