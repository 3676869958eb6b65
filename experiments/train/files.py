"""One run directory's files while it trains (``RunFiles``: metrics.jsonl, TensorBoard,
checkpoints, the policy export), and reading or setting aside what an earlier segment wrote."""
from __future__ import annotations

import contextlib
import errno
import json
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Sequence

from tensorboardX import SummaryWriter

from domcur_jax import checkpoint
from domcur_jax.checkpoint import os_error
from domcur_jax.distributed import is_primary
from experiments.train.plan import RunPlan

if TYPE_CHECKING:
    from domcur_jax.train import TrainState


ERROR_LOG = "write_error.log"  # in the run directory: the full traceback of a failed write


class FailedWrite(Exception):
    """``what`` (words) could not be written to ``path``: ``error``, the OSError behind it."""

    def __init__(self, what: str, path: Path, error: OSError):
        self.what, self.path, self.error = what, path, error
        super().__init__(f"could not write {what} {path}: {reason(error)}")


def reason(error: OSError) -> str:
    """The OS's words for ``error`` and its errno name, e.g. 'No space left on device (ENOSPC)'."""
    name = errno.errorcode.get(error.errno or 0)
    text = error.strerror or str(error) or type(error).__name__
    return f"{text} ({name})" if name else text


@contextlib.contextmanager
def writing(what: str, path: Path, log: Path) -> Iterator[None]:
    """Turn an OSError behind a write into ``FailedWrite``; its traceback goes to ``log``
    (if even that can be written)."""
    try:
        yield
    except Exception as error:
        cause = os_error(error)
        if cause is None:
            raise
        try:
            with open(log, "a") as f:
                f.write(f"could not write {what} {path}:\n{traceback.format_exc()}\n")
        except OSError:
            pass
        raise FailedWrite(what, path, cause) from error


def write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def kept_metrics(path: Path, iteration: int) -> tuple[list[str], float]:
    """metrics.jsonl's lines of iterations 1..``iteration`` (without a line cut short by a
    kill), and the last one's wall_s, the training time so far."""
    if not path.is_file():
        return [], 0.0
    kept, wall_s = [], 0.0
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if record.get("iteration", iteration + 1) <= iteration:
            kept.append(line)
            wall_s = record.get("wall_s", wall_s)
    return kept, wall_s


def truncate_metrics(path: Path, iteration: int) -> float:
    """Keep the lines of iterations 1..``iteration`` in metrics.jsonl; returns their wall_s."""
    if not path.is_file():
        return 0.0
    kept, wall_s = kept_metrics(path, iteration)
    write_atomically(path, "".join(line + "\n" for line in kept))
    return wall_s


def read_metrics(path: Path) -> list[dict]:
    """The lines of metrics.jsonl, one dict per iteration (a line cut short by a kill is skipped)."""
    rows = []
    for line in path.read_text().splitlines() if path.is_file() else []:
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    return rows


def keep_earlier_results(out: Path, names: Sequence[str]) -> None:
    """Before an extended run writes new results, rename the earlier ones
    (summary.json -> summary.iteration<N>.json, the figure alike): nothing is overwritten."""
    summary = out / "summary.json"
    if not summary.is_file():
        return
    iterations = json.loads(summary.read_text()).get("iterations", "earlier")
    for name in names:
        path = out / name
        if path.is_file():
            path.replace(path.with_name(f"{path.stem}.iteration{iterations}{path.suffix}"))


class RunFiles:
    """The files one run directory accumulates while training: metrics.jsonl, TensorBoard
    events, full checkpoints (every ``checkpoint_every`` iterations) and the policy export.
    Resumed at iteration ``start``, the logs are cut back to it first (TensorBoard through
    purge_step), so every iteration is logged once, and wall_s goes on from the kept time.
    In a multi-host run only the primary process writes logs; every process saves the
    checkpoints (orbax writes each process's shards)."""

    def __init__(self, plan: RunPlan, steps_per_iteration: int, start: int):
        self.plan = plan
        self.steps_per_iteration = steps_per_iteration
        metrics_path = plan.out / "metrics.jsonl"
        self.primary = is_primary()
        self.wall_offset = 0.0
        if plan.resume:  # the primary cuts the log back; other processes of a multi-host run only read it
            cut = truncate_metrics(metrics_path, start) if self.primary else kept_metrics(metrics_path, start)[1]
            self.wall_offset = cut
        kept = kept_metrics(metrics_path, start)[0]
        self.metrics: dict[str, float] = json.loads(kept[-1]) if kept else {}
        self.log = open(metrics_path, "a") if self.primary else None
        self.writer = None
        if self.primary:
            self.writer = SummaryWriter(str(plan.out / "tb"), purge_step=start + 1 if plan.resume else None)

    @property
    def error_log(self) -> Path:
        return self.plan.out / ERROR_LOG

    @property
    def checkpoints(self) -> Path:
        return self.plan.out / "checkpoints"

    def record(self, iteration: int, raw: dict, segment_s: float) -> None:
        """Log the metrics of completed iteration ``iteration`` (1-based)."""
        metrics = {k: float(v) for k, v in raw.items()}
        metrics["iteration"] = iteration
        metrics["env_steps"] = iteration * self.steps_per_iteration
        metrics["wall_s"] = self.wall_offset + segment_s
        self.metrics = metrics
        if not self.primary:
            return
        with writing("the metrics line", self.plan.out / "metrics.jsonl", self.error_log):
            self.log.write(json.dumps(metrics) + "\n")
            self.log.flush()
        with writing("the TensorBoard events", self.plan.out / "tb", self.error_log):
            for key, value in metrics.items():
                self.writer.add_scalar(f"train/{key}", value, iteration)

    def checkpoint_due(self, iteration: int) -> bool:
        """Whether ``--checkpoint-every`` asks for a checkpoint after ``iteration``."""
        every = self.plan.checkpoint_every
        return bool(every) and iteration % every == 0

    def save(self, ts: TrainState) -> None:
        if self.plan.checkpoint_every:
            step = int(ts.iteration)
            with writing("the checkpoint", self.checkpoints / str(step), self.error_log):
                checkpoint.save(self.checkpoints, ts, self.error_log)
        if self.writer is not None:
            with writing("the TensorBoard events", self.plan.out / "tb", self.error_log):
                self.writer.flush()

    def finish(self, ts: TrainState) -> None:
        """The final full checkpoint (unless --checkpoint-every 0) and the policy export."""
        self.save(ts)
        policy = self.plan.out / "policy"
        with writing("the policy export", policy / str(int(ts.iteration)), self.error_log):
            checkpoint.save_policy(policy, ts, self.error_log)
        self.close()

    def close(self) -> None:
        if self.primary:
            self.writer.close()
            self.log.close()
