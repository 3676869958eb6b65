"""Deciding what ``experiments.evaluate`` does, before anything is written: the env, preset,
sizes, collectors and the learned policies (restored from ``--runs`` or planned for training
here); every bad input is a ``UsageError`` (one line, exit code 2)."""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import TYPE_CHECKING

import envs
from domcur_jax.checkpoint import CheckpointError
from experiments import collectors as registry
from experiments.cli import UsageError, new_output_dir
from experiments.configs import scene as scene_presets
from experiments.evaluate.policies import LearnedCollector, planned, training_plan
from experiments.evaluate.settings import (TRAIN_FRACTION, XI_ERROR_AFTER, EvalSettings, default_settings,
                                           scene_settings)
from experiments.run_dir import load_policy, read_run

if TYPE_CHECKING:
    from experiments.configs.presets import Preset


@dataclasses.dataclass
class EvalPlan:
    """One evaluation: what it measures, with which collectors, into which directory."""

    env_name: str
    preset_name: str
    settings: EvalSettings
    out: Path
    collectors: list[str]
    policies: dict[str, LearnedCollector]
    env_overrides: dict
    notes: list[str]
    random_action_std: float  # of the ``random`` collectors without a sigma of their own
    scene: str | None = None  # the scene file of --env scene


def _settings(args: argparse.Namespace, env_name: str, preset: Preset) -> EvalSettings:
    if env_name == scene_presets.SCENE_ENV:
        scene_length = envs.make(env_name, **preset.env_overrides).episode_length
        base = scene_settings(args.scene, preset.size, scene_length)
    else:
        base = default_settings(env_name, preset.size)
    settings = dataclasses.replace(
        base,
        episodes=args.episodes or base.episodes,
        seeds=args.seeds or base.seeds,
        episode_length=args.episode_length or base.episode_length,
        identifier_steps=args.evaluator_steps or base.identifier_steps,
        next_state_steps=args.evaluator_steps or base.next_state_steps,
        prediction_after=args.prediction_after or base.prediction_after,
        first_seed=args.first_seed,
    )
    if settings.episodes < 4:
        raise UsageError(f"--episodes must be >= 4 (an 80/20 split per collector), got {settings.episodes}")
    after = settings.prediction_after
    if not isinstance(after, int) or isinstance(after, bool) or after < 0:
        raise UsageError(f"prediction_after (Table II's n) must be an integer >= 0, got {after!r}")
    return dataclasses.replace(settings, sequence_steps=min(settings.sequence_steps, settings.episode_length),
                               batch_size=min(settings.batch_size, max(1, round(TRAIN_FRACTION * settings.episodes))))


def _collectors(chosen: list[str] | None, env_name: str) -> list[str]:
    names = registry.names(env_name)
    if not chosen:
        return names
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise UsageError(f"unknown collector(s) {', '.join(unknown)} for {env_name}; allowed: {', '.join(names)}")
    if registry.REFERENCE[env_name] not in chosen:
        raise UsageError(f"--collectors must include {registry.REFERENCE[env_name]!r}: Table II predicts its "
                         f"transitions")
    return [n for n in names if n in chosen]


def _short_episode_notes(env_name: str, settings: EvalSettings) -> list[str]:
    notes, steps = [], settings.sequence_steps
    after = XI_ERROR_AFTER[env_name]
    if steps < after:
        notes.append(f"episodes of {steps} steps: Table I reports the xi error after {steps} samples instead of {after}")
    if steps < settings.prediction_after:
        notes.append(f"episodes of {steps} steps: Table II reports the next-state error after {steps} observed "
                     f"samples instead of {settings.prediction_after}")
    return notes


def _new_out(given: str | None, env_name: str, preset_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(given) if given else Path("evaluations") / f"{env_name}-{preset_name}-{stamp}"

    def occupied(out: Path) -> str:
        hint = f"; reuse its policies with --runs {out / 'runs'}/*" if (out / "runs").is_dir() else ""
        return f"exists and is not empty; choose a new directory{hint}"

    return new_output_dir(out, occupied=occupied)


def _policies(args: argparse.Namespace, env_name: str, preset: Preset, collectors: list[str], out: Path,
              env_overrides: dict, notes: list[str]) -> dict[str, LearnedCollector]:
    """The learned collectors: from --runs (checked and restored), the others planned for training here."""
    needed = [m for m in registry.policy_methods(env_name) if m in collectors]
    policies: dict[str, LearnedCollector] = {}
    for raw in args.runs or []:
        run = read_run(Path(raw), env_name, env_overrides, registry.policy_methods(env_name))
        if run.method in policies:
            raise UsageError(f"--runs: two runs of method {run.method!r} ({policies[run.method].run.path}, {raw})")
        if run.method in needed:
            policies[run.method] = LearnedCollector(run)
        else:
            notes.append(f"--runs {raw} ({run.method}) is not among the chosen collectors; ignored")
    for method in needed:
        if method in policies:
            continue
        run_plan = training_plan(env_name, method, preset, out / "runs" / f"{env_name}-{method}",
                                 iterations=args.train_iterations, num_envs=args.train_num_envs)
        policies[method] = planned(run_plan)
        notes.append(f"{method}: no --runs given, trains it here ({run_plan.iterations} iterations, "
                     f"preset {preset.name}) into {run_plan.out}")
    for policy in policies.values():
        if not policy.trained_here:
            try:
                load_policy(policy.run, env_name, env_overrides)
            except CheckpointError as error:
                raise UsageError(f"--runs {policy.run.path}: {error}") from None
    return policies


def plan_from_args(args: argparse.Namespace) -> EvalPlan:
    """Validate everything, check and restore --runs; raises UsageError and writes nothing."""
    if not args.env:
        raise UsageError(f"--env is required; allowed: {', '.join(sorted(registry.REGISTRY))}")
    env_name = args.env
    if env_name not in registry.REGISTRY:
        known = env_name in envs.names()
        raise UsageError(f"{'no evaluation defined for' if known else 'unknown'} environment {env_name!r}; "
                         f"allowed: {', '.join(sorted(registry.REGISTRY))}")
    try:
        preset = scene_presets.preset_for(env_name, args.preset, args.scene)
    except ValueError as error:
        raise UsageError(str(error)) from None
    settings = _settings(args, env_name, preset)
    collectors = _collectors(args.collectors, env_name)
    notes = _short_episode_notes(env_name, settings)
    env_overrides = dict(preset.env_overrides)
    try:
        envs.make(env_name, **env_overrides, episode_length=settings.episode_length)
    except ValueError as error:
        raise UsageError(str(error)) from None
    out = _new_out(args.out, env_name, preset.name)
    policies = _policies(args, env_name, preset, collectors, out, env_overrides, notes)
    return EvalPlan(env_name=env_name, preset_name=preset.name, settings=settings, out=out, collectors=collectors,
                policies=policies, env_overrides=env_overrides, notes=notes,
                random_action_std=preset.train.random_action_std, scene=args.scene)
