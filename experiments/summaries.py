"""Per-environment summaries of evaluation rollouts (what ``summary.json`` reports)."""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np


def spots_summary(env: Any, obs: jax.Array) -> dict[str, Any]:
    """Spot and honeypot statistics of episodes ``obs (T+1, B, 3)``.

    ``spot_entry_fraction[i]``: fraction of episodes whose position was inside spot i at
    some step; ``all_spots_fraction``: fraction that entered all three;
    ``honeypot_step_fraction``: fraction of all steps (t = 1..T) spent in the honeypot.
    """
    positions = obs[1:, :, :2]
    regions = jax.vmap(jax.vmap(env.region))(positions)  # (T, B)
    entered = jnp.stack([jnp.any(regions == i, axis=0) for i in range(3)], axis=-1)  # (B, 3)
    return {
        "spot_entry_fraction": [float(x) for x in np.asarray(jnp.mean(entered, axis=0))],
        "all_spots_fraction": float(jnp.mean(jnp.all(entered, axis=-1))),
        "honeypot_step_fraction": float(jnp.mean(regions == 3)),
        "episodes": int(obs.shape[1]),
        "steps_per_episode": int(obs.shape[0] - 1),
    }


SUMMARIES: dict[str, Callable[[Any, jax.Array], dict[str, Any]]] = {"spots": spots_summary}
