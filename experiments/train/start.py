"""Where a run starts: a fresh state, another run's warm-up (``WarmStart``) or, resumed, its
newest intact checkpoint; and the config.json a new run records."""
from __future__ import annotations

import dataclasses
import json
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from domcur_jax import checkpoint, xla_flags
from domcur_jax.distributed import is_primary
from domcur_jax.train import TrainState, buffer_capacity
from experiments.cli import UsageError
from experiments.train.files import write_atomically
from experiments.train.plan import RunPlan

if TYPE_CHECKING:
    from envs.base import Env


@dataclasses.dataclass(frozen=True)
class WarmStart:
    """A TrainState to continue from instead of a fresh ``init_fn`` state.

    Meant for the end of another run's model-only warm-up: nothing of the policy learns
    there, so the warm-up of a config that differs only in ``method`` is this run's own
    (domcur_jax.train; tests/test_train.py checks that curiosity continued from a
    domain-curiosity warm-up equals curiosity trained from the start). ``source`` says
    where it came from; config.json records it, and metrics.jsonl starts after it.
    """

    state: TrainState
    source: str


def config_record(plan: RunPlan) -> dict:
    """What config.json records of a new run: its settings, backend, devices and whether XLA's
    deterministic operations are on (``domcur_jax.xla_flags``: --deterministic or the user's XLA_FLAGS)."""
    record = {
        "env": plan.env_name, "preset": plan.preset_name, "method": plan.method,
        "seed": plan.seed, "iterations": plan.iterations,
        "eval_episodes": plan.eval_episodes, "eval_steps": plan.eval_steps,
        "checkpoint_every": plan.checkpoint_every,
        "env_overrides": plan.env_overrides,
        "train": dataclasses.asdict(plan.train_config),
        "backend": jax.default_backend(), "jax_version": jax.__version__,
        "deterministic": xla_flags.deterministic(),  # XLA's deterministic GPU operations on (--deterministic)
        "devices": plan.devices,  # of the first segment; a resume may use another count
    }
    if plan.seed_group is not None:
        record["seed_group"] = plan.seed_group
    return record


def _restore(plan: RunPlan, fresh: TrainState) -> TrainState:
    """The run's newest intact checkpoint; newer unreadable ones are named and set aside
    (moved, not deleted) so that their iterations can be saved anew."""
    directory = plan.out / "checkpoints"
    if is_primary():
        for partial in checkpoint.remove_partial(directory):  # left by a failed or killed save
            print(f"[domcur-jax] removed the half-written checkpoint {partial}")
    restored = checkpoint.restore_intact(directory, fresh)
    for step, why in restored.skipped:
        if not is_primary():  # one process moves it
            continue
        moved = checkpoint.set_aside(directory, step)
        print(f"[domcur-jax] checkpoint {directory / str(step)} is unreadable ({why}); moved it to {moved} "
              f"and continue from {directory / str(restored.step)}")
    return restored.state


def start_state(plan: RunPlan, fresh: TrainState, warm_start: WarmStart | None) -> TrainState:
    """The state a run starts from: its checkpoint (resume), a warm start, or ``fresh``;
    writes config.json for a new run (and the extended length for a resumed one)."""
    plan.out.mkdir(parents=True, exist_ok=True)
    if plan.resume:
        record = json.loads((plan.out / "config.json").read_text())
        if record["iterations"] != plan.iterations and is_primary():
            record["iterations"] = plan.iterations
            write_atomically(plan.out / "config.json", json.dumps(record, indent=2))
        return _restore(plan, fresh)
    record = config_record(plan)
    ts = fresh
    if warm_start is not None:
        ts = jax.tree.map(jnp.array, warm_start.state)  # a device copy the run may donate
        record["warm_start"] = {"source": warm_start.source, "iteration": int(ts.iteration)}
        print(f"[domcur-jax] starting at iteration {int(ts.iteration)} from {warm_start.source}")
        checkpoint.save(plan.out / "checkpoints", ts)  # so that --resume works before the first periodic save
    if is_primary():
        (plan.out / "config.json").write_text(json.dumps(record, indent=2))
    return ts


def buffer_episodes(plan: RunPlan, env: Env) -> int:
    """The model buffer's capacity: a resumed run's from its checkpoint (so that it restores
    on another device count too), a new run's fitted to the memory of its devices."""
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
