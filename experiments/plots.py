"""Figures written by the command-line tools (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SPOT_COLOURS = ("tab:green", "tab:purple", "tab:orange")
# Trajectory colours: none of them near a spot's or the honeypot's, so a path never reads as a region.
PATH_COLOURS = ("tab:blue", "tab:red", "black", "tab:cyan", "tab:brown", "tab:pink", "tab:olive", "tab:gray")
LEARNING_CURVES = "learning_curves.png"


def _save(fig: Any, path: str | Path) -> Path:
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def spots_arena(ax: Any, env: Any) -> None:
    """The arena's wall, the three spots and the honeypot (filled discs, labelled), axis labels."""
    half = env.arena_half_width
    ax.add_patch(plt.Rectangle((-half, -half), 2 * half, 2 * half, fill=False, color="black"))
    for i, centre in enumerate(np.asarray(env.spot_centres)):
        ax.add_patch(plt.Circle(centre, env.spot_radius, color=SPOT_COLOURS[i], alpha=0.35,
                                label=f"spot {i} (region)"))
    ax.add_patch(plt.Circle(np.asarray(env.honeypot_centre), env.honeypot_radius, color="gold", alpha=0.5,
                            label="honeypot (region)"))
    ax.set_xlim(-half - 0.5, half + 0.5)
    ax.set_ylim(-half - 0.5, half + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def spots_trajectories(env: Any, rollout: Any, path: str | Path, count: int = 5, title: str = "") -> Path:
    """``count`` trajectories of ``rollout.obs (T+1, B, 3)`` over the arena, spots and
    honeypot drawn; the legend tells the paths (lines, one colour each) from the regions."""
    obs = np.asarray(rollout.obs)
    fig, ax = plt.subplots(figsize=(7.2, 5.2))
    spots_arena(ax, env)
    for b in range(min(count, obs.shape[1])):
        ax.plot(obs[:, b, 0], obs[:, b, 1], color=PATH_COLOURS[b % len(PATH_COLOURS)], lw=1.0, alpha=0.9,
                label=f"episode {b + 1} (path)")
    ax.plot(obs[0, :count, 0], obs[0, :count, 1], "k.", ms=6, label="start")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7)  # beside the arena, off the paths
    ax.set_title(title or "SpotsAndHoneypots trajectories")
    return _save(fig, path)


def findbox_ee_paths(env: Any, rollout: Any, path: str | Path, count: int = 5, title: str = "") -> Path:
    """End-effector (tool centre point) paths of ``count`` episodes seen from above, each
    with its box's outline in the same colour and a cross where it first touched the box
    (the paper's Fig. 3 view)."""
    obs = np.asarray(rollout.obs)[:, :count]  # (T+1, n, 14)
    ee = np.asarray(jax.vmap(jax.vmap(env.ee_position_at))(obs[..., :7]))  # (T+1, n, 3)
    xi = np.asarray(rollout.xi)[:count]
    touched = np.asarray(rollout.info["box_contact_force"])[:, :count] > 0  # (T, n)
    half = env.box_half_size
    fig, ax = plt.subplots(figsize=(5, 5))
    x_lo, x_hi = env.box_x_range
    y_lo, y_hi = env.box_y_range
    ax.add_patch(plt.Rectangle((x_lo - half, y_lo - half), x_hi - x_lo + 2 * half, y_hi - y_lo + 2 * half,
                               fill=False, ls=":", color="grey", label="box range"))
    for b in range(ee.shape[1]):
        colour = f"C{b}"
        ax.add_patch(plt.Rectangle((xi[b, 0] - half, xi[b, 1] - half), 2 * half, 2 * half,
                                   fill=False, color=colour, lw=1.5))
        ax.plot(ee[:, b, 0], ee[:, b, 1], color=colour, lw=1.0)
        if touched[:, b].any():
            t = int(touched[:, b].argmax()) + 1
            ax.plot(ee[t, b, 0], ee[t, b, 1], "x", color=colour, ms=8)
    ax.plot(ee[0, 0, 0], ee[0, 0, 1], "k.", ms=8, label="start")
    ax.plot([0], [0], "ks", ms=6, label="robot base")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(title or "PandaFindBox end-effector paths (x: first box contact)")
    return _save(fig, path)


def fetchslide_puck_paths(env: Any, rollout: Any, path: str | Path, count: int = 5, title: str = "") -> Path:
    """Puck (solid) and gripper (dashed) paths of ``count`` episodes on the table, from above."""
    from envs import fetch_slide  # imports mujoco, which reads MUJOCO_GL: not at a tool's start

    obs = np.asarray(rollout.obs)[:, :count]
    puck = obs[..., fetch_slide.PUCK_POS]
    gripper = obs[..., fetch_slide.GRIPPER_POS]
    xi = np.asarray(rollout.xi)[:count, 0]
    fig, ax = plt.subplots(figsize=(6, 5))
    for b in range(obs.shape[1]):
        colour = f"C{b}"
        ax.plot(puck[:, b, 0], puck[:, b, 1], color=colour, lw=1.5, label=f"puck, friction {xi[b]:.2f}")
        ax.plot(gripper[:, b, 0], gripper[:, b, 1], color=colour, lw=0.8, ls="--")
        ax.plot(puck[0, b, 0], puck[0, b, 1], "o", color=colour, ms=5)
    ax.plot(gripper[0, 0, 0], gripper[0, 0, 1], "k.", ms=8, label="gripper start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(title or "FetchSlide puck (solid) and gripper (dashed) paths")
    return _save(fig, path)


def scene_observations(env: Any, rollout: Any, path: str | Path, count: int = 5, title: str = "",
                       max_dims: int = 8) -> Path:
    """Each observation entry (up to ``max_dims``) of ``count`` episodes against time, one
    panel per entry; the legend gives each episode's xi (any scene env)."""
    obs = np.asarray(rollout.obs)  # (T+1, B, o)
    xi = np.asarray(rollout.xi)
    dims = min(obs.shape[-1], max_dims)
    fig, axes = plt.subplots(dims, 1, figsize=(7, 1.6 * dims + 0.6), sharex=True, squeeze=False)
    t = np.arange(obs.shape[0]) * env.dt
    for b in range(min(count, obs.shape[1])):
        label = "xi = " + ", ".join(f"{v:.3g}" for v in xi[b])
        for d in range(dims):
            axes[d, 0].plot(t, obs[:, b, d], color=f"C{b}", lw=1.0, label=label if d == 0 else None)
    for d in range(dims):
        axes[d, 0].set_ylabel(f"obs[{d}]")
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=6, loc="upper right")
    axes[0, 0].set_title(title or f"{env.scene.name}: observations ({', '.join(env.xi_labels())})", fontsize=9)
    return _save(fig, path)


# Figure written by ``experiments.run`` for each environment: (file name, function).
RUN_FIGURES = {
    "spots": ("trajectories.png", spots_trajectories),
    "findbox": ("ee_paths.png", findbox_ee_paths),
    "fetchslide": ("puck_paths.png", fetchslide_puck_paths),
    "scene": ("observations.png", scene_observations),
}


def learning_curves(metrics: list[dict], path: str | Path, title: str = "") -> Path:
    """A run's training against env steps, from its metrics.jsonl rows: r_cur, the model loss,
    the episode return and the cost terms' shares of |reward|, one panel each."""
    steps = np.array([m["env_steps"] for m in metrics], float)
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    panels = [(axes[0, 0], ["r_cur"], "r_cur (mean per step)"), (axes[0, 1], ["model_loss"], "model loss"),
              (axes[1, 0], ["episode_return"], "episode return"),
              (axes[1, 1], ["control_cost_share", "contact_cost_share"], "cost share of |reward|")]
    for ax, keys, ylabel in panels:
        for key in keys:
            values = np.array([m.get(key, np.nan) for m in metrics], float)
            ax.plot(steps, values, marker="o" if len(steps) <= 12 else None, ms=3, lw=1.2, label=key)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(keys) > 1:
            ax.legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    if not metrics:  # e.g. a policy continued from another run's warm-up, with no iteration of its own
        axes[0, 0].text(0.5, 0.5, "no training iterations in this run", ha="center", transform=axes[0, 0].transAxes)
    fig.suptitle(title or "learning curves", fontsize=10)
    return _save(fig, path)


# --- evaluation figures ---


def spots_transitions(env: Any, s: Any, s_next: Any, path: str | Path, count: int = 300, title: str = "") -> Path:
    """Independent transitions (e.g. the Uniform collector's): ``count`` segments from s to s'
    (positions of ``s``, ``s_next`` (M, >=2), a dot at each start) over the arena."""
    s = np.asarray(s).reshape(-1, np.shape(s)[-1])[:count]
    s_next = np.asarray(s_next).reshape(-1, np.shape(s_next)[-1])[:count]
    fig, ax = plt.subplots(figsize=(5, 5))
    spots_arena(ax, env)
    for i, (a, b) in enumerate(zip(s, s_next)):
        ax.plot([a[0], b[0]], [a[1], b[1]], color="C0", lw=0.8, alpha=0.7, label="s -> s'" if i == 0 else None)
    ax.plot(s[:, 0], s[:, 1], "k.", ms=2, label="s")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title or f"SpotsAndHoneypots: {len(s)} independent transitions")
    return _save(fig, path)


def error_curves(curves: dict, path: str | Path, xlabel: str, ylabel: str, title: str = "",
                 baseline: float | None = None, baseline_label: str = "", logx: bool = False,
                 logy: bool = False, mark: float | None = None) -> Path:
    """One curve per entry of ``curves`` {label: (x, mean, spread)} with a shaded +-spread band;
    optional horizontal ``baseline`` and a vertical dotted line at ``mark``."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (label, (x, mean, spread)) in enumerate(curves.items()):
        x, mean, spread = np.asarray(x), np.asarray(mean, float), np.asarray(spread, float)
        ax.plot(x, mean, color=f"C{i}", lw=1.5, label=label, marker="o" if len(x) <= 12 else None, ms=4)
        if np.any(spread > 0):
            ax.fill_between(x, mean - spread, mean + spread, color=f"C{i}", alpha=0.2, lw=0)
    if baseline is not None:
        ax.axhline(baseline, color="grey", ls="--", lw=1.0, label=baseline_label or None)
    if mark is not None:
        ax.axvline(mark, color="grey", ls=":", lw=1.0)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def validation_curves(panels: dict[str, dict[str, list]], path: str | Path, title: str = "") -> Path:
    """One panel per model kind {panel title: {label: [(steps, losses) per seed]}}: each
    collector's validation loss against updates, one line per seed, the first seed labelled."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.5), squeeze=False)
    for ax, (panel, curves) in zip(axes[0], panels.items()):
        for i, (label, seeds) in enumerate(curves.items()):
            for k, (steps, losses) in enumerate(seeds):
                ax.plot(steps, losses, color=f"C{i}", lw=1.0, alpha=1.0 if k == 0 else 0.5,
                        label=label if k == 0 else None)
        ax.set_yscale("log")
        ax.set_xlabel("updates")
        ax.set_ylabel("validation loss (normalised units)")
        ax.set_title(panel)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title)
    return _save(fig, path)


def region_errors(bars: dict[str, dict[str, float]], path: str | Path, title: str = "",
                  ylabel: str = "contribution to the mean squared error") -> Path:
    """Stacked bars, one per collector {label: {region: contribution}}: how much of each
    collector's error comes from each region (the stack's height is the overall error)."""
    labels = list(bars)
    regions = list(next(iter(bars.values()))) if bars else []
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(labels) + 3), 4.8))
    bottom = np.zeros(len(labels))
    colours = {"spot 0": SPOT_COLOURS[0], "spot 1": SPOT_COLOURS[1], "spot 2": SPOT_COLOURS[2],
               "honeypot": "gold", "wall": "tab:gray", "elsewhere": "tab:blue"}
    for j, region in enumerate(regions):
        values = np.array([bars[label][region] for label in labels])
        ax.bar(np.arange(len(labels)), values, bottom=bottom, color=colours.get(region, f"C{j}"), label=region)
        bottom += values
    for x, total in enumerate(bottom):
        ax.text(x, total, f"{total:.3g}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(np.arange(len(labels)))
    ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)
