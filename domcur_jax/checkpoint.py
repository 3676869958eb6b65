"""Orbax checkpoints of the whole TrainState (optimiser states, normalisers, buffer, RNG).

``save(directory, ts)`` writes ``directory/<iteration>``; ``restore(directory, like)``
reads the latest one into the structure of ``like`` (e.g. ``init_fn(key)``), so a
resumed run continues exactly where it stopped. A checkpoint that is missing, unreadable
or has another structure raises ``CheckpointError`` with one clear line.

``save_policy`` writes a lean export: the TrainState with its model replay buffer cut to
one empty slot (policy, model, normalisers and optimisers stay), enough to collect with
the policy (``experiments.evaluate``) at a small fraction of a full checkpoint's size,
but not to continue training as the run would have. ``trained_state_dir`` picks a run
directory's full checkpoints, or else its policy export.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp


class CheckpointError(ValueError):
    pass


def _manager(directory: Path) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        directory.absolute(), options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
    )


def save(directory: str | Path, ts: Any) -> int:
    """Save ``ts`` under its iteration number; returns that number."""
    step = int(jax.device_get(ts.iteration))
    with _manager(Path(directory)) as manager:
        if step in manager.all_steps():  # already saved (e.g. periodic save at the last step)
            return step
        manager.save(step, args=ocp.args.StandardSave(ts), force=True)
        manager.wait_until_finished()
    return step


def lean(ts: Any) -> Any:
    """``ts`` with its model buffer cut to one empty pair slot (same tree, tiny arrays)."""
    buffer = ts.buffer
    return ts.replace(buffer=buffer.replace(
        obs=buffer.obs[:1] * 0, actions=buffer.actions[:1] * 0, valid=buffer.valid[:1] & False,
        cursor=buffer.cursor * 0,
    ))


def save_policy(directory: str | Path, ts: Any) -> int:
    """Save ``lean(ts)`` under its iteration number; returns that number."""
    return save(directory, lean(ts))


def trained_state_dir(run_dir: str | Path) -> Path | None:
    """Where a run directory's trained state is: checkpoints/ (full) if it holds one,
    else policy/ (the lean export), else None."""
    for name in ("checkpoints", "policy"):
        if latest_step(Path(run_dir) / name) is not None:
            return Path(run_dir) / name
    return None


def latest_step(directory: str | Path) -> int | None:
    path = Path(directory)
    if not path.is_dir():
        return None
    with _manager(path) as manager:
        return manager.latest_step()


def restore(directory: str | Path, like: Any) -> Any:
    """The latest checkpoint under ``directory``, with the structure of ``like``."""
    path = Path(directory)
    step = latest_step(path)
    if step is None:
        raise CheckpointError(f"no checkpoint found in {path}")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
        with _manager(path) as manager:
            return manager.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as error:  # orbax raises several types for mismatches
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(
            f"checkpoint {path / str(step)} does not match this configuration: {first_line}"
        ) from None
