"""The evaluation's learned collectors: the trained policies it runs, from ``--runs``
directories or trained here.

``training_plan`` builds the ``RunPlan`` of a policy that no ``--runs`` directory provides;
``train_policies`` runs those plans, curiosity continuing from domain curiosity's
model-only warm-up when both are trained here.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

import jax
import numpy as np

from experiments.cli import UsageError
from experiments.run_dir import TrainedRun, load_policy
from experiments.train.loop import execute
from experiments.train.plan import RunPlan, new_run_plan
from experiments.train.start import WarmStart

if TYPE_CHECKING:
    from domcur_jax.train import TrainState
    from experiments.configs.presets import Preset


@dataclasses.dataclass
class LearnedCollector:
    """One learned collector: its run directory and, when trained here, the plan that trains it."""

    run: TrainedRun
    training: RunPlan | None = None  # None: given with --runs
    warm_start: str | None = None  # whose model-only warm-up a policy trained here continued

    @property
    def trained_here(self) -> bool:
        return self.training is not None


def training_plan(env_name: str, method: str, preset: Preset, out: Path, iterations: int | None = None,
                  num_envs: int | None = None) -> RunPlan:
    """The run plan of ``method`` with ``preset`` (seed 0) into ``out``; None keeps the preset's size.
    A scene's preset (``configs.scene.preset_for``) carries its file in ``env_overrides["scene"]``,
    so the policy trains on that scene, as ``experiments.run --scene FILE.toml`` would.
    Raises UsageError for settings the TrainConfig refuses."""
    try:
        train_config = dataclasses.replace(preset.train, method=method, num_envs=num_envs or preset.train.num_envs)
    except (TypeError, ValueError) as error:
        raise UsageError(f"training {method}: {error}") from None
    return new_run_plan(env_name, preset, train_config, seed=0, out=out, iterations=iterations)


def planned(plan: RunPlan) -> LearnedCollector:
    """The collector that ``plan`` trains here."""
    return LearnedCollector(TrainedRun(method=plan.method, path=plan.out, config=plan.train_config), training=plan)


def _shares_warmup(first: RunPlan, second: RunPlan) -> bool:
    """Whether ``second`` can continue from ``first``'s model-only warm-up: same seed and
    length, configs equal but for the method (the warm-up does not depend on it;
    domcur_jax.train)."""
    return (first.seed == second.seed and first.iterations == second.iterations
            and dataclasses.replace(first.train_config, method=second.method) == second.train_config
            and first.env_overrides == second.env_overrides)


def train_policies(policies: Iterable[LearnedCollector], env_name: str, env_overrides: dict) -> None:
    """Train (in order) and restore the policies trained here; a later one continues from an
    earlier one's model-only warm-up where ``_shares_warmup`` allows."""
    done: dict[str, RunPlan] = {}
    warmups: dict[str, WarmStart] = {}
    for policy in policies:
        run_plan = policy.training
        if run_plan is None:
            continue
        method = policy.run.method
        print(f"[domcur-jax] evaluate: training the {method} policy into {policy.run.path}")
        donor = next((d for d in warmups if _shares_warmup(done[d], run_plan)), None)
        warm_start = warmups.get(donor)
        if warm_start is not None:
            policy.warm_start = warm_start.source
            print(f"[domcur-jax] evaluate: {method} continues from the {donor} run's model-only warm-up")
        end_of_warmup = min(run_plan.train_config.model_warmup, run_plan.iterations)
        kept: list[TrainState] = []

        def keep_warmup(ts, end=end_of_warmup, kept=kept):
            if int(ts.iteration) == end:
                # A host copy: the next train_step donates ts, and a second device copy of
                # the model buffer could overflow the device memory it was sized to fill.
                kept.append(jax.tree.map(lambda x: np.array(x, copy=True), ts))

        execute(run_plan, warm_start=warm_start, on_state=None if warm_start else keep_warmup)
        if kept:
            warmups[method] = WarmStart(
                kept[0], f"the model-only warm-up of {policy.run.path} ({method}, iterations 1-{end_of_warmup})")
        done[method] = run_plan
        load_policy(policy.run, env_name, env_overrides)
