"""The GPU measurements a release needs, as steps that each fit a time budget.

    python scripts/gpu_session.py RESULTS_DIR [--seconds 570] [--steps NAME ...] [--policies DIR]

Runs the steps below in this order, each only if the time it is expected to need is still
left of ``--seconds``, and packs what each step wrote into ``RESULTS_DIR/<step>.tar.gz`` as soon as
it ends (small JSON, figures and lean policy exports; never full checkpoints):

  findbox_train  the findbox gpu preset for seeds 0-3 as one vmapped train_step (lean run
                 directories), then benchmarks/results/findbox_seeds_gpu.json's rows
  findbox_eval   Tables I and II of findbox on seed 0's domain-curiosity policy, from this
                 session's findbox_train or from ``--policies`` (an unpacked findbox_train)
  peers          benchmarks.peers: findbox at 2048 envs, spots at 4096 and 16384
  fetchslide     the fetchslide Tables I and II (its gpu preset's policies trained there)
  spots          the spots gpu preset, end to end
  findbox_probe  benchmarks.findbox_model_probe at its gpu size, the preset's model and the pair loss
  env_throughput benchmarks.steps_per_sec: env-only rollouts of findbox and fetchslide at
                 256, 1024, 4096 and 16384 envs

``--steps`` picks a subset (default: all, in this order). Every command's output goes to
``RESULTS_DIR/<step>/log.txt``; ``RESULTS_DIR/session.json`` says what ran, for how long and what was skipped.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SEEDS = (0, 1, 2, 3)
FINDBOX_RUNS = Path("runs/findbox-gpu-seeds")
# Seconds each step is expected to take on one H100 (compiles included); a step starts only
# if this much is left.
EXPECTED_S = {"findbox_train": 420, "findbox_eval": 300, "peers": 420, "fetchslide": 540, "spots": 480,
              "findbox_probe": 240, "env_throughput": 280}
ENV_SIZES = ("256", "1024", "4096", "16384")  # env_throughput's num_envs


def run(command: list[str], log: Path, timeout: float) -> int:
    """``command`` in the repo root with its output appended to ``log``; its exit code (124 on timeout)."""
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


def findbox_train(out: Path, left: float) -> None:
    log = out / "log.txt"
    started = time.time()
    run(python("-m", "experiments.run", "--env", "findbox", "--preset", "gpu", "--seeds", *map(str, SEEDS),
               "--checkpoint-every", "0", "--out", str(FINDBOX_RUNS)), log, left - 30)
    copy_run_files(FINDBOX_RUNS, out / "runs")
    run(python("-m", "benchmarks.findbox_seeds", str(FINDBOX_RUNS), "--train-seconds", f"{time.time() - started:.0f}",
               "--json", str(out / "findbox_seeds_gpu.json")), log, 60)


def findbox_eval(out: Path, left: float, policies: Path | None) -> None:
    runs = FINDBOX_RUNS if (FINDBOX_RUNS / "seed0" / "config.json").is_file() else policies
    if runs is None or not (runs / "seed0" / "config.json").is_file():
        (out / "log.txt").write_text("[session] no findbox policies: run findbox_train first or pass --policies\n")
        return
    run(python("-m", "experiments.evaluate", "--env", "findbox", "--preset", "gpu", "--runs", str(runs / "seed0"),
               "--seeds", "1", "--episodes", "2000", "--evaluator-steps", "1500",
               "--collectors", "random", "random_reach", "domain_curiosity", "box_reach",
               "--out", str(out / "evaluation")), out / "log.txt", left - 20)


def peers(out: Path, left: float) -> None:
    log = out / "log.txt"
    deadline = time.time() + left
    run(python("-m", "benchmarks.peers", "--env", "findbox", "--num-envs", "2048", "--out", str(out)), log,
        0.55 * left)
    run(python("-m", "benchmarks.peers", "--env", "spots", "--num-envs", "4096", "16384", "--out", str(out)), log,
        deadline - time.time() - 10)


def fetchslide(out: Path, left: float) -> None:
    run(python("-m", "experiments.evaluate", "--env", "fetchslide", "--preset", "gpu", "--seeds", "2",
               "--out", str(out / "evaluation")), out / "log.txt", left - 20)


def spots(out: Path, left: float) -> None:
    run(python("-m", "experiments.run", "--env", "spots", "--preset", "gpu", "--checkpoint-every", "0",
               "--out", "runs/spots-gpu"), out / "log.txt", left - 20)
    copy_run_files(Path("runs/spots-gpu"), out / "run")


def findbox_probe(out: Path, left: float) -> None:
    log = out / "log.txt"
    deadline = time.time() + left
    run(python("-m", "benchmarks.findbox_model_probe", "--size", "gpu", "--json", str(out / "probe_preset.json")),
        log, 0.6 * left)
    run(python("-m", "benchmarks.findbox_model_probe", "--size", "gpu", "--context", "pair", "--target", "delta",
               "--json", str(out / "probe_pair_delta.json")), log, deadline - time.time() - 10)


def env_throughput(out: Path, left: float) -> None:
    log = out / "log.txt"
    deadline = time.time() + left
    run(python("-m", "benchmarks.steps_per_sec", "--env", "findbox", "--parts", "env", "--num-envs", *ENV_SIZES,
               "--repeats", "2", "--json", str(out / "findbox_env.json")), log, 0.55 * left)
    run(python("-m", "benchmarks.steps_per_sec", "--env", "fetchslide", "--parts", "env", "--num-envs", *ENV_SIZES,
               "--repeats", "2", "--json", str(out / "fetchslide_env.json")), log, deadline - time.time() - 10)


STEPS = {"findbox_train": findbox_train, "findbox_eval": findbox_eval, "peers": peers, "fetchslide": fetchslide,
         "spots": spots, "findbox_probe": findbox_probe, "env_throughput": env_throughput}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python scripts/gpu_session.py", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="folder for the packed results (created)")
    p.add_argument("--seconds", type=float, default=570.0, help="time budget of the whole session (default 570)")
    p.add_argument("--steps", nargs="+", choices=list(STEPS), default=list(STEPS), help="steps to run, in order")
    p.add_argument("--policies", type=Path, help="findbox_eval: a findbox_train 'runs' folder from an earlier session")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    record = {"steps": [], "skipped": []}
    for name in [s for s in STEPS if s in args.steps]:
        left = args.seconds - (time.time() - started)
        if left < EXPECTED_S[name]:
            record["skipped"].append({"step": name, "left_s": round(left), "needs_s": EXPECTED_S[name]})
            continue
        step_out = out / name
        step_out.mkdir(exist_ok=True)
        step_started = time.time()
        extra = (args.policies,) if name == "findbox_eval" else ()
        STEPS[name](step_out, left, *extra)
        with tarfile.open(out / f"{name}.tar.gz", "w:gz") as tar:
            tar.add(step_out, arcname=name)
        shutil.rmtree(step_out)
        record["steps"].append({"step": name, "seconds": round(time.time() - step_started)})
        (out / "session.json").write_text(json.dumps(record, indent=1))
        print(f"[session] {name} done in {time.time() - step_started:.0f} s", flush=True)
    (out / "session.json").write_text(json.dumps(record, indent=1))
    print(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
