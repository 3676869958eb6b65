"""Orbax checkpoints of the whole TrainState (optimiser states, normalisers, buffer, RNG).

``save(directory, ts)`` writes ``directory/<iteration>``; ``restore(directory, like)``
reads the newest one that restores into the structure of ``like`` (e.g.
``init_fn(key)``), so a resumed run continues exactly where it stopped; a newer one that
is unreadable (a save cut short) is skipped with a message naming it. When none restores
(missing, unreadable, another structure) it raises ``CheckpointError`` with one clear line.

``save_policy`` writes a lean export: the TrainState with its model replay buffer cut to
one empty slot (policy, model, normalisers and optimisers stay), enough to collect with
the policy (``experiments.evaluate``) at a small fraction of a full checkpoint's size,
but not to continue training as the run would have. ``trained_state_dir`` picks a run
directory's full checkpoints, or else its policy export.
"""
from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
import shutil
import sys
from pathlib import Path
from typing import Any, Iterator

import jax
import orbax.checkpoint as ocp


class CheckpointError(ValueError):
    pass


def _manager(directory: Path) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        directory.absolute(), options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
    )


TMP_SUFFIX = ".orbax-checkpoint-tmp"


def remove_partial(directory: str | Path) -> list[Path]:
    """Remove the half-written checkpoints (``*.orbax-checkpoint-tmp``) under ``directory``
    that a failed or killed save left; returns them."""
    path = Path(directory)
    partial = sorted(path.glob(f"*{TMP_SUFFIX}*")) if path.is_dir() else []
    for p in partial:
        shutil.rmtree(p, ignore_errors=True)
    return partial


def os_error(error: BaseException) -> OSError | None:
    """The OSError (disk full, quota, permissions) behind ``error``, if one is in its chain."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, OSError):
            return error
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return None


@contextlib.contextmanager
def _absl_errors_to(log: Path | None) -> Iterator[None]:
    """Orbax logs each failure of its background threads with a traceback through absl:
    with ``log``, those records go to that file (opened only if one comes), not stderr."""
    if log is None:
        yield
        return
    absl_logger = logging.getLogger("absl")
    handler = logging.FileHandler(log, delay=True)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    propagate = absl_logger.propagate
    absl_logger.addHandler(handler)
    absl_logger.propagate = False
    try:
        yield
    finally:
        absl_logger.propagate = propagate
        absl_logger.removeHandler(handler)
        try:
            handler.close()
        except OSError:  # the log's own flush on a full disk
            pass


def save(directory: str | Path, ts: Any, log: Path | None = None) -> int:
    """Save ``ts`` under its iteration number; returns that number. A save that fails
    leaves no half-written step behind (the earlier steps stay) and raises; ``log``
    receives orbax's own error reports instead of stderr."""
    step = int(jax.device_get(ts.iteration))
    try:
        with _absl_errors_to(log), _manager(Path(directory)) as manager:
            if step in manager.all_steps():  # already saved (e.g. periodic save at the last step)
                return step
            manager.save(step, args=ocp.args.StandardSave(ts), force=True)
            manager.wait_until_finished()
    except BaseException:
        remove_partial(directory)
        raise
    return step


def lean(ts: Any) -> Any:
    """``ts`` with its model buffer cut to one empty pair slot (same tree, tiny arrays)."""
    buffer = ts.buffer
    return ts.replace(buffer=buffer.replace(
        obs=buffer.obs[:1] * 0, actions=buffer.actions[:1] * 0, valid=buffer.valid[:1] & False,
        cursor=buffer.cursor * 0,
    ))


def save_policy(directory: str | Path, ts: Any, log: Path | None = None) -> int:
    """Save ``lean(ts)`` under its iteration number; returns that number."""
    return save(directory, lean(ts), log)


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


def all_steps(directory: str | Path) -> list[int]:
    path = Path(directory)
    if not path.is_dir():
        return []
    with _manager(path) as manager:
        return sorted(manager.all_steps())


def buffer_episodes(directory: str | Path, step: int) -> int | None:
    """Episodes in checkpoint ``step``'s model buffer, read from its metadata (the capacity
    depends on the devices it ran on), or None when the metadata does not say."""
    absl_logger = logging.getLogger("absl")
    level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)  # orbax warns about a metadata file it does not need here
    try:
        meta = ocp.StandardCheckpointer().metadata((Path(directory) / str(step) / "default").absolute())
        tree = getattr(meta, "item_metadata", meta)
        tree = getattr(tree, "tree", tree)
        return 2 * int(tree["buffer"]["obs"].shape[0])  # obs (pairs, 2, T+1, obs_size)
    except Exception:  # another metadata layout
        return None
    finally:
        absl_logger.setLevel(level)


def _is_read_leftover(unraisable: Any) -> bool:
    """A read coroutine orbax left pending when another read failed, or its closed loop."""
    code = getattr(unraisable.object, "cr_code", None)
    if code is not None and "orbax" in code.co_filename:
        return True
    return isinstance(unraisable.exc_value, RuntimeError) and "Event loop is closed" in str(unraisable.exc_value)


@contextlib.contextmanager
def _quiet_failed_reads() -> Iterator[None]:
    """When one array of a checkpoint fails to read, orbax's other read coroutines are
    dropped, and Python prints each as it collects it ('Exception ignored in: <coroutine>',
    'Event loop is closed'): hundreds of lines. Swallow those (only those) while reading."""
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        if not _is_read_leftover(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook
    logger = logging.getLogger("asyncio")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    except BaseException:
        gc.collect()  # collect the dropped coroutines while the hook is in place
        raise
    finally:
        logger.setLevel(level)
        sys.unraisablehook = previous


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def _restore_step(path: Path, step: int, abstract: Any) -> Any:
    with _quiet_failed_reads(), _manager(path) as manager:
        return manager.restore(step, args=ocp.args.StandardRestore(abstract))


@dataclasses.dataclass
class Restored:
    state: Any
    step: int
    skipped: list[tuple[int, str]]  # newer steps that did not restore: (step, first error line)


def restore_intact(directory: str | Path, like: Any) -> Restored:
    """The newest checkpoint under ``directory`` that restores into the structure of
    ``like``, and the newer ones it had to skip; CheckpointError when none restores."""
    path = Path(directory)
    steps = all_steps(path)
    if not steps:
        raise CheckpointError(f"no checkpoint found in {path}")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    skipped: list[tuple[int, str]] = []
    for step in reversed(steps):
        try:
            return Restored(_restore_step(path, step, abstract), step, skipped)
        except Exception as error:  # orbax raises several types for unreadable or mismatched data
            skipped.append((step, _first_line(error)))
    newest, why = skipped[0]
    raise CheckpointError(
        f"no checkpoint in {path} restores (unreadable, or of another configuration); "
        f"{path / str(newest)}: {why}"
    )


def restore(directory: str | Path, like: Any) -> Any:
    """The newest intact checkpoint under ``directory``, with the structure of ``like``;
    says on stdout which newer ones it skipped."""
    restored = restore_intact(directory, like)
    for step, why in restored.skipped:
        print(f"[domcur-jax] checkpoint {Path(directory) / str(step)} is unreadable ({why}); "
              f"using {Path(directory) / str(restored.step)}")
    return restored.state


def set_aside(directory: str | Path, step: int) -> Path:
    """Move checkpoint ``step`` out of ``directory`` (into ``<directory>.unreadable/``), so
    that the step can be saved anew; nothing is deleted."""
    path = Path(directory)
    target = path.with_name(path.name + ".unreadable") / str(step)
    target.parent.mkdir(exist_ok=True)
    if target.exists():
        target = target.with_name(f"{step}.{len(list(target.parent.iterdir()))}")
    shutil.move(str(path / str(step)), str(target))
    return target
