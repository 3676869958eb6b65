"""Training the evaluation's learned collectors that no ``--runs`` directory provides.

``training_plan`` builds the ``experiments.run.Plan`` of one such policy directly (no
argparse); ``train_policies`` runs them, curiosity continuing from domain curiosity's
model-only warm-up when both are trained here.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Iterable

from experiments.cli import UsageError
from experiments.runs_io import PolicyRun, load_policy


def training_plan(env_name: str, method: str, preset: Any, out: Path, iterations: int | None = None,
                  num_envs: int | None = None):
    """The run plan of ``method`` with ``preset`` (seed 0) into ``out``; None keeps the preset's size.
    A scene's preset (``configs.scene.preset_for``) carries its file in ``env_overrides["scene"]``,
    so the policy trains on that scene, as ``experiments.run --scene FILE.toml`` would.
    Raises UsageError for settings the TrainConfig refuses."""
    from experiments import run

    try:
        train_config = dataclasses.replace(preset.train, method=method, num_envs=num_envs or preset.train.num_envs)
    except (TypeError, ValueError) as error:
        raise UsageError(f"training {method}: {error}") from None
    return run.Plan(
        env_name=env_name, preset_name=preset.name, description=preset.description, method=method, seed=0,
        iterations=iterations or preset.iterations, eval_episodes=run.DEFAULTS["eval_episodes"], eval_steps=None,
        checkpoint_every=run.DEFAULTS["checkpoint_every"], out=out, resume=False, train_config=train_config,
        env_overrides=dict(preset.env_overrides),
    )


def _shares_warmup(first: PolicyRun, second: PolicyRun) -> bool:
    """Whether ``second`` can continue from ``first``'s model-only warm-up: both trained
    here, same seed and length, configs equal but for the method (the warm-up does not
    depend on it; domcur_jax.train)."""
    a, b = first.run_plan, second.run_plan
    return (first.trained_here and second.trained_here and a.seed == b.seed and a.iterations == b.iterations
            and dataclasses.replace(a.train_config, method=b.method) == b.train_config
            and a.env_overrides == b.env_overrides)


def train_policies(policies: Iterable[PolicyRun], env_name: str, env_overrides: dict) -> None:
    """Train (in order) and restore the policies marked ``trained_here``; a later one continues
    from an earlier one's model-only warm-up where ``_shares_warmup`` allows."""
    import jax
    import numpy as np

    from experiments import run as run_cli

    done: dict[str, PolicyRun] = {}
    warmups: dict[str, run_cli.WarmStart] = {}
    for policy in policies:
        if not policy.trained_here:
            continue
        print(f"[domcur-jax] evaluate: training the {policy.method} policy into {policy.path}")
        run_plan = policy.run_plan
        donor = next((d for d in warmups if _shares_warmup(done[d], policy)), None)
        warm_start = warmups.get(donor)
        if warm_start is not None:
            policy.warm_start = warm_start.source
            print(f"[domcur-jax] evaluate: {policy.method} continues from the {donor} run's model-only warm-up")
        end_of_warmup = min(run_plan.train_config.model_warmup, run_plan.iterations)
        kept: list = []

        def keep_warmup(ts, end=end_of_warmup, kept=kept):
            if int(ts.iteration) == end:
                # A host copy: the next train_step donates ts, and a second device copy of
                # the model buffer could overflow the device memory it was sized to fill.
                kept.append(jax.tree.map(lambda x: np.array(x, copy=True), ts))

        run_cli.execute(run_plan, warm_start=warm_start, on_state=None if warm_start else keep_warmup)
        if kept:
            warmups[policy.method] = run_cli.WarmStart(
                kept[0], f"the model-only warm-up of {policy.path} ({policy.method}, iterations 1-{end_of_warmup})")
        done[policy.method] = policy
        load_policy(policy, env_name, env_overrides)
