"""When to stop training a model on its validation losses, and which update to keep.

The rule (``Patience``): validation losses arrive one check at a time. A check *improves* when
its loss is below ``(1 - min_rel_improvement)`` times the loss of the last improving check (the
first check always improves). Training stops at the check that makes ``patience`` consecutive
checks without an improvement, or when the update budget runs out. The update kept is the one
with the lowest validation loss seen (NaN never wins), whether or not it improved by the margin.

``PlateauTracker`` applies the rule check by check (the training loop feeds it);
``stop_check`` applies it to a whole list of losses (for tests and for reading old curves).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence


@dataclasses.dataclass(frozen=True)
class Patience:
    """Stop after ``patience`` validation checks without a relative improvement of ``min_rel_improvement``."""

    patience: int
    min_rel_improvement: float = 0.0

    def __post_init__(self):
        if not isinstance(self.patience, int) or self.patience < 1:
            raise ValueError(f"patience must be a positive integer, got {self.patience!r}")
        if not 0.0 <= self.min_rel_improvement < 1.0:
            raise ValueError(f"min_rel_improvement must be in [0, 1), got {self.min_rel_improvement}")


@dataclasses.dataclass
class PlateauTracker:
    """The state of the rule after the checks seen so far (``update`` feeds one more)."""

    rule: Patience | None  # None: never stop early, only keep the best
    reference: float = math.inf  # loss of the last improving check
    checks_without_improvement: int = 0
    best_loss: float = math.inf
    best_index: int = -1  # index of the check with the lowest loss (-1: none yet)
    checks: int = 0

    def update(self, loss: float) -> bool:
        """Record one check's loss; True if training should stop now."""
        index, self.checks = self.checks, self.checks + 1
        if loss < self.best_loss:  # NaN compares False: never kept
            self.best_loss, self.best_index = loss, index
        if self.rule is None:
            return False
        margin = self.rule.min_rel_improvement * abs(self.reference) if math.isfinite(self.reference) else 0.0
        if loss < self.reference - margin:
            self.reference, self.checks_without_improvement = loss, 0
        else:
            self.checks_without_improvement += 1
        return self.checks_without_improvement >= self.rule.patience


def stop_check(losses: Sequence[float], rule: Patience | None) -> tuple[int, int]:
    """(index of the check at which training stops, index of the check kept) for ``losses``
    fed in order; the stop index is the last one if the rule never fires."""
    tracker = PlateauTracker(rule)
    for index, loss in enumerate(losses):
        if tracker.update(float(loss)):
            return index, tracker.best_index
    return len(losses) - 1, tracker.best_index
