"""Figures written by the command-line tools (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SPOT_COLOURS = ("tab:green", "tab:purple", "tab:orange")


def spots_trajectories(env: Any, obs: Any, path: str | Path, count: int = 5, title: str = "") -> Path:
    """``count`` trajectories of ``obs (T+1, B, 3)`` over the arena, spots and honeypot drawn."""
    obs = np.asarray(obs)
    fig, ax = plt.subplots(figsize=(5, 5))
    half = env.arena_half_width
    ax.add_patch(plt.Rectangle((-half, -half), 2 * half, 2 * half, fill=False, color="black"))
    for i, centre in enumerate(np.asarray(env.spot_centres)):
        ax.add_patch(plt.Circle(centre, env.spot_radius, color=SPOT_COLOURS[i], alpha=0.35, label=f"spot {i}"))
    ax.add_patch(plt.Circle(np.asarray(env.honeypot_centre), env.honeypot_radius, color="gold", alpha=0.5, label="honeypot"))
    for b in range(min(count, obs.shape[1])):
        ax.plot(obs[:, b, 0], obs[:, b, 1], lw=1.0, alpha=0.9)
        ax.plot(obs[0, b, 0], obs[0, b, 1], "k.", ms=6)
    ax.set_xlim(-half - 0.5, half + 0.5)
    ax.set_ylim(-half - 0.5, half + 0.5)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title or "SpotsAndHoneypots trajectories")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
