"""One-line checks of config fields, shared by the config dataclasses (``bkf.ModelConfig``,
``ppo.PPOConfig``, ``config.TrainConfig``): each names the setting and what is allowed."""
from __future__ import annotations

from typing import Any, Sequence


def check_one_of(name: str, value: Any, allowed: Sequence[str]) -> None:
    """ValueError (one line, naming the setting) unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(allowed)}")


def check_positive_ints(values: dict[str, Any], optional: bool = False) -> None:
    """ValueError naming the first setting that is not a positive int (``optional``: or None)."""
    for name, value in values.items():
        if optional and value is None:
            continue
        if not isinstance(value, int) or value <= 0:
            raise ValueError(f"{name} must be a positive integer{' or None' if optional else ''}, got {value!r}")
