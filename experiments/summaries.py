"""Per-environment summaries of evaluation rollouts (what ``summary.json`` reports).

Each summary takes the evaluation environment and the ``Rollout`` of the trained policy
(time-major: ``obs (T+1, B, obs_size)``, per-step ``info`` entries ``(T, B)``).
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax.evaluation import box_fit


def spots_summary(env: Any, rollout: Any) -> dict[str, Any]:
    """Spot and honeypot statistics.

    ``spot_entry_fraction[i]``: fraction of episodes whose position was inside spot i at
    some step; ``all_spots_fraction``: fraction that entered all three;
    ``honeypot_step_fraction``: fraction of all steps (t = 1..T) spent in the honeypot.
    """
    obs = rollout.obs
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


def first_true_step(flags: np.ndarray) -> np.ndarray:
    """(B,) 1-based index of the first True step of ``flags (T, B)``; 0 where never True."""
    flags = np.asarray(flags, bool)
    return np.where(flags.any(axis=0), flags.argmax(axis=0) + 1, 0)


EDGE_BINS = ("0", "1", "2", "3+")  # findbox: episodes by how many side faces of the box they touched


def findbox_summary(env: Any, rollout: Any) -> dict[str, Any]:
    """Box contact statistics.

    ``box_touched_fraction``: fraction of episodes with a robot–box contact force > 0 at
    some step; ``mean_steps_to_first_contact`` and ``median_steps_to_first_contact``: mean
    and median over those episodes of the 1-based step of the first such contact (null if
    none touched); ``table_contact_step_fraction``: fraction of steps with robot–table contact.

    What the contacts pin down (``domcur_jax.evaluation.box_fit``: the faces of the contact
    points at each contact step's end state): ``edges_touched_mean``, the mean number of the
    box's side faces (+x, -x, +y, -y; each pins one coordinate of xi) an episode touched,
    ``edges_touched_fractions``, the fraction of episodes that touched 0, 1, 2 or 3+ of them,
    and ``box_top_touched_fraction`` (the top is not an edge: it pins xi to the box's square);
    ``mean_box_contact_steps`` / ``median_box_contact_steps`` per episode.
    """
    from envs.panda_findbox import NUM_JOINTS  # imports mujoco, which reads MUJOCO_GL: not at a tool's start

    box_force = np.asarray(rollout.info["box_contact_force"])  # (T, B)
    first = first_true_step(box_force > 0)
    touched = first > 0
    table_force = np.asarray(rollout.info["contact_cost"]) - box_force
    contact = (box_force > 0).T  # (B, T)
    qpos = np.swapaxes(np.asarray(rollout.obs)[1:, :, :NUM_JOINTS], 0, 1)  # each step's end state
    xi = np.asarray(rollout.xi)
    points, valid = box_fit.box_contact_points(env, qpos, xi, contact)
    faces = box_fit.episode_faces(box_fit.touched_faces(points, xi[:, None, None], env.box_half_size, valid))
    edges = faces[:, : box_fit.SIDE_FACES].sum(axis=1)
    steps = contact.sum(axis=1)
    return {
        "box_touched_fraction": float(touched.mean()),
        "mean_steps_to_first_contact": float(first[touched].mean()) if touched.any() else None,
        "median_steps_to_first_contact": float(np.median(first[touched])) if touched.any() else None,
        "box_contact_step_fraction": float((box_force > 0).mean()),
        "table_contact_step_fraction": float((table_force > 1e-6).mean()),
        "episodes": int(box_force.shape[1]),
        "steps_per_episode": int(box_force.shape[0]),
        "edges_touched_mean": float(edges.mean()),
        "edges_touched_fractions": {label: float(np.mean(np.minimum(edges, len(EDGE_BINS) - 1) == k))
                                    for k, label in enumerate(EDGE_BINS)},
        "box_top_touched_fraction": float(faces[:, box_fit.SIDE_FACES].mean()),
        "mean_box_contact_steps": float(steps.mean()),
        "median_box_contact_steps": float(np.median(steps)),
    }


def fetchslide_summary(env: Any, rollout: Any) -> dict[str, Any]:
    """Puck statistics: ``puck_moved_fraction``, the fraction of episodes in which the puck
    got more than ``fetch_slide.PUCK_MOVED_TOL`` (x, y) from its start at some step, the
    mean 1-based step at which it first did, and the mean final (x, y) displacement."""
    from envs import fetch_slide  # imports mujoco, which reads MUJOCO_GL: not at a tool's start

    puck = np.asarray(rollout.obs[..., fetch_slide.PUCK_POS])  # (T+1, B, 3)
    displacement = np.linalg.norm(puck[1:, :, :2] - puck[:1, :, :2], axis=-1)  # (T, B)
    first = first_true_step(displacement > fetch_slide.PUCK_MOVED_TOL)
    moved = first > 0
    return {
        "puck_moved_fraction": float(moved.mean()),
        "mean_steps_to_puck_moved": float(first[moved].mean()) if moved.any() else None,
        "mean_final_puck_displacement_m": float(displacement[-1].mean()),
        "episodes": int(puck.shape[1]),
        "steps_per_episode": int(puck.shape[0] - 1),
    }


def scene_summary(env: Any, rollout: Any) -> dict[str, Any]:
    """What any scene's data cover: ``obs_std_within_episode`` (per observation entry, the std
    over an episode's steps, averaged over episodes: how much the collector moves each entry),
    the mean control cost per step and the fraction of steps with a contact cost."""
    obs = np.asarray(rollout.obs)  # (T+1, B, o)
    contact = np.asarray(rollout.info["contact_cost"])  # (T, B)
    return {
        "scene": env.scene.name,
        "xi_labels": list(env.xi_labels()),
        "obs_std_within_episode": [float(v) for v in obs.std(axis=0).mean(axis=0)],
        "mean_control_cost_per_step": float(np.mean(np.asarray(rollout.info["control_cost"]))),
        "contact_step_fraction": float((contact > 0).mean()),
        "episodes": int(obs.shape[1]),
        "steps_per_episode": int(obs.shape[0] - 1),
    }


SUMMARIES: dict[str, Callable[[Any, Any], dict[str, Any]]] = {
    "spots": spots_summary,
    "findbox": findbox_summary,
    "fetchslide": fetchslide_summary,
    "scene": scene_summary,
}
