"""Deciding what ``experiments.run`` does, before anything is written: a new run or several
seeds trained together (``RunPlan``, ``SeedGroupPlan``) from the command line, or the
recorded plan of a run to resume; every bad input is a ``UsageError`` (one line, exit code 2)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax

import envs
from domcur_jax import checkpoint
from domcur_jax.config import METHODS, TrainConfig
from domcur_jax.sharding import num_envs_error
from experiments.cli import UsageError, new_output_dir
from experiments.configs import scene as scene_presets
from experiments.run_dir import CONFIG_FILE, SEEDS_FILE, is_run_dir, is_seeds_dir, train_config_from_record

if TYPE_CHECKING:
    from experiments.configs.presets import Preset

# Defaults of the flags that config.json records; None in the parser, so that --resume can
# tell a flag given from one left out.
DEFAULTS = {"method": "domain_curiosity", "preset": "auto", "seed": 0, "eval_episodes": 100,
            "checkpoint_every": 100}


@dataclasses.dataclass
class RunPlan:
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
    train_config: TrainConfig
    env_overrides: dict = dataclasses.field(default_factory=dict)
    seed_group: list[int] | None = None  # the seeds it was trained with, under one vmap
    finished: bool = False  # resumed with nothing left to do: trained and evaluated
    devices: int = 1  # devices its episodes are split over (--devices; not recorded as a setting)
    measured: dict = dataclasses.field(default_factory=dict)  # the preset's measured claims (Preset.measured)


@dataclasses.dataclass
class SeedGroupPlan:
    """Several seeds' runs, trained as one vmapped train_step; ``runs[i].out`` lie in ``out``."""

    out: Path
    runs: list[RunPlan]

    @property
    def seeds(self) -> list[int]:
        return [run.seed for run in self.runs]


def runs_of(plan: RunPlan | SeedGroupPlan) -> list[RunPlan]:
    """The run directories a plan trains: its seeds', or the one."""
    return plan.runs if isinstance(plan, SeedGroupPlan) else [plan]


def new_run_plan(env_name: str, preset: Preset, train_config: TrainConfig, seed: int, out: Path,
                 iterations: int | None = None, eval_episodes: int = DEFAULTS["eval_episodes"],
                 eval_steps: int | None = None, checkpoint_every: int = DEFAULTS["checkpoint_every"],
                 seed_group: list[int] | None = None) -> RunPlan:
    """A new run: ``train_config`` (the preset's, for one method and size) trained from seed
    ``seed`` into ``out``; ``iterations`` None: the preset's."""
    return RunPlan(
        env_name=env_name, preset_name=preset.name, description=preset.description, method=train_config.method,
        seed=seed, iterations=iterations or preset.iterations, eval_episodes=eval_episodes, eval_steps=eval_steps,
        checkpoint_every=checkpoint_every, out=out, resume=False, train_config=train_config,
        env_overrides=dict(preset.env_overrides), seed_group=seed_group, measured=dict(preset.measured),
    )


def _check_seeds(args: argparse.Namespace) -> None:
    if args.seed is not None and args.seeds is not None:
        raise UsageError("--seed and --seeds exclude each other: one seed with --seed S, several with --seeds S ...")
    for seed in ([args.seed] if args.seed is not None else []) + (args.seeds or []):
        if seed < 0:
            raise UsageError(f"seeds must be >= 0, got {seed}")
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        raise UsageError(f"--seeds repeats a seed: {' '.join(map(str, args.seeds))}")


def _occupied(out: Path) -> str:
    """Why a new run does not go into the non-empty directory ``out``."""
    if is_run_dir(out) or is_seeds_dir(out):
        return f"is an existing run directory; continue it with --resume {out}"
    return "exists and is not a run directory (nor empty)"


def _given(args: argparse.Namespace, name: str) -> Any:
    value = getattr(args, name)
    return DEFAULTS.get(name) if value is None else value


def plan_from_args(args: argparse.Namespace) -> RunPlan | SeedGroupPlan:
    """Validate everything and decide what to do; raises UsageError, writes nothing."""
    _check_seeds(args)
    plan = _plan_resume(args) if args.resume else _plan_new(args)
    runs = runs_of(plan)
    if not all(run.finished for run in runs):
        devices = _devices(args.devices, runs[0].train_config.num_envs)
        for run in runs:
            run.devices = devices
    return plan


def _hosts() -> int:
    return jax.process_count()


def _devices(requested: int | None, num_envs: int) -> int:
    """The devices a run splits its episodes over: ``--devices`` or every visible one (of
    every host); num_envs must split evenly over them."""
    visible = jax.device_count()
    if requested is not None and requested > visible:
        raise UsageError(f"--devices {requested}: only {visible} device(s) visible")
    count = requested or visible
    if error := num_envs_error(num_envs, count):
        raise UsageError(error)
    return count


def _plan_new(args: argparse.Namespace) -> RunPlan | SeedGroupPlan:
    if not args.env:
        raise UsageError(f"--env is required; allowed: {', '.join(envs.names())}")
    env_name, method = args.env, _given(args, "method")
    if env_name not in envs.names():
        raise UsageError(f"unknown environment {env_name!r}; allowed: {', '.join(envs.names())}")
    if method not in METHODS:
        raise UsageError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    try:
        preset = scene_presets.preset_for(env_name, _given(args, "preset"), args.scene)
        train_config = dataclasses.replace(preset.train, method=method,
                                           num_envs=args.num_envs or preset.train.num_envs)
    except (TypeError, ValueError) as error:
        raise UsageError(str(error)) from None
    assert isinstance(train_config, TrainConfig)
    stamp = time.strftime("%Y%m%d-%H%M%S")

    def run_plan(seed: int, out: Path, seed_group: list[int] | None = None) -> RunPlan:
        return new_run_plan(env_name, preset, train_config, seed, out, iterations=args.iterations,
                            eval_episodes=_given(args, "eval_episodes"), eval_steps=args.eval_steps,
                            checkpoint_every=_given(args, "checkpoint_every"), seed_group=seed_group)

    if args.out is None and _hosts() > 1:  # the default name has the time, which differs between hosts
        raise UsageError("a multi-host run needs --out: one run directory that every host sees")
    if args.seeds is None:
        seed = _given(args, "seed")
        out = Path(args.out) if args.out else Path("runs") / f"{env_name}-{method}-seed{seed}-{stamp}"
        new_output_dir(out, occupied=_occupied)
        return run_plan(seed, out)
    names = "-".join(map(str, args.seeds))
    out = Path(args.out) if args.out else Path("runs") / f"{env_name}-{method}-seeds{names}-{stamp}"
    new_output_dir(out, occupied=_occupied)
    return SeedGroupPlan(out, [run_plan(s, out / f"seed{s}", list(args.seeds)) for s in args.seeds])


def _read_json(path: Path, what: str) -> dict:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise UsageError(f"--resume: unreadable {what} {path} ({type(error).__name__}: {error})") from None
    if not isinstance(record, dict):
        raise UsageError(f"--resume: {what} {path} is not a JSON object")
    return record


def _saved_run(out: Path) -> RunPlan:
    """The plan recorded in a run directory's config.json, to continue it."""
    saved = _read_json(out / CONFIG_FILE, CONFIG_FILE)
    try:
        preset = scene_presets.preset_for(saved["env"], saved["preset"], saved.get("env_overrides", {}).get("scene"))
        return RunPlan(
            env_name=saved["env"], preset_name=preset.name, description=preset.description,
            measured=dict(preset.measured), method=saved["method"], seed=int(saved["seed"]), iterations=int(saved["iterations"]),
            # runs recorded before these settings were: the defaults they ran with
            eval_episodes=saved.get("eval_episodes", DEFAULTS["eval_episodes"]),
            eval_steps=saved.get("eval_steps"),
            checkpoint_every=saved.get("checkpoint_every", DEFAULTS["checkpoint_every"]),
            out=out, resume=True, train_config=train_config_from_record(saved["train"]),
            env_overrides=dict(saved.get("env_overrides", {})), seed_group=saved.get("seed_group"),
        )
    except (KeyError, TypeError, ValueError) as error:
        raise UsageError(f"--resume: config.json {out / 'config.json'} does not describe a run of this "
                         f"version ({type(error).__name__}: {error})") from None


def _check_resume_flags(args: argparse.Namespace, runs: list[RunPlan], is_batch: bool) -> None:
    """Flags that would change a recorded setting are refused: a resumed run is the same run."""
    run = runs[0]
    recorded = {
        "env": run.env_name, "method": run.method, "num_envs": run.train_config.num_envs,
        "eval_episodes": run.eval_episodes, "eval_steps": run.eval_steps,
        "checkpoint_every": run.checkpoint_every,
        "seeds" if is_batch else "seed": [r.seed for r in runs] if is_batch else run.seed,
    }
    if args.preset is not None:
        try:
            given = scene_presets.preset_for(run.env_name, args.preset, run.env_overrides.get("scene")).name
        except ValueError as error:
            raise UsageError(str(error)) from None
        if given != run.preset_name:
            raise UsageError(f"--resume {args.resume}: --preset {args.preset} ({given}) conflicts with the run's "
                             f"preset {run.preset_name} (config.json); only --iterations may change")
    for name, value in recorded.items():
        given = getattr(args, name, None)
        if given is not None and given != value:
            flag = "--" + name.replace("_", "-")
            shown = " ".join(map(str, given)) if isinstance(given, list) else given
            raise UsageError(f"--resume {args.resume}: {flag} {shown} conflicts with the run's {value} "
                             f"(config.json); only --iterations may change")
    if args.seed is not None and is_batch or args.seeds is not None and not is_batch:
        raise UsageError(f"--resume {args.resume}: {'--seed' if is_batch else '--seeds'} does not fit a "
                         f"{'--seeds' if is_batch else 'single-seed'} run; only --iterations may change")
    if args.iterations is not None and args.iterations < run.iterations:
        raise UsageError(f"--resume {args.resume}: --iterations {args.iterations} is below the run's "
                         f"{run.iterations}; a resume can only extend a run")


def _is_finished(run: RunPlan) -> bool:
    """Trained to ``run.iterations`` and evaluated: summary.json says so."""
    path = run.out / "summary.json"
    try:
        return path.is_file() and json.loads(path.read_text()).get("iterations") == run.iterations
    except ValueError:
        return False


def _plan_resume(args: argparse.Namespace) -> RunPlan | SeedGroupPlan:
    if args.out:
        raise UsageError("--resume DIR continues DIR; do not combine it with --out")
    out = Path(args.resume)
    is_batch = is_seeds_dir(out)
    if is_batch:
        seeds = _read_json(out / SEEDS_FILE, SEEDS_FILE).get("seeds")
        if not isinstance(seeds, list) or not seeds:
            raise UsageError(f"--resume: {out / SEEDS_FILE} lists no seeds")
        runs = [_saved_run(out / f"seed{s}") for s in seeds]
    elif is_run_dir(out):
        runs = [_saved_run(out)]
    else:
        raise UsageError(f"--resume {out}: not a run directory (no config.json)")
    _check_resume_flags(args, runs, is_batch)
    for run in runs:
        run.iterations = args.iterations or run.iterations
        run.finished = _is_finished(run)
        if not run.finished and checkpoint.latest_step(run.out / "checkpoints") is None:
            why = "it was run with --checkpoint-every 0" if run.checkpoint_every == 0 else "none was written"
            raise UsageError(f"--resume {out}: no full checkpoint in {run.out / 'checkpoints'} ({why}); "
                             "it cannot be continued")
    return SeedGroupPlan(out, runs) if is_batch else runs[0]
