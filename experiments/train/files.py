"""One run directory's files while it trains (``RunFiles``: metrics.jsonl, TensorBoard,
checkpoints, the policy export), and reading or setting aside what an earlier segment wrote."""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from experiments.train.plan import RunPlan

if TYPE_CHECKING:
    from domcur_jax.train import TrainState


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
        from tensorboardX import SummaryWriter

        from domcur_jax.distributed import is_primary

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
        self.log.write(json.dumps(metrics) + "\n")
        self.log.flush()
        for key, value in metrics.items():
            self.writer.add_scalar(f"train/{key}", value, iteration)

    def periodic_checkpoint(self, ts: TrainState, iteration: int) -> None:
        every = self.plan.checkpoint_every
        if every and iteration % every == 0:
            self.save(ts)

    def save(self, ts: TrainState) -> None:
        from domcur_jax import checkpoint

        if self.plan.checkpoint_every:
            checkpoint.save(self.checkpoints, ts)
        if self.writer is not None:
            self.writer.flush()

    def finish(self, ts: TrainState) -> None:
        """The final full checkpoint (unless --checkpoint-every 0) and the policy export."""
        from domcur_jax import checkpoint

        self.save(ts)
        checkpoint.save_policy(self.plan.out / "policy", ts)
        self.close()

    def close(self) -> None:
        if self.primary:
            self.writer.close()
            self.log.close()
