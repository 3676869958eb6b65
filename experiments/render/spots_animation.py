"""SpotsAndHoneypots episodes as a matplotlib animation (no OpenGL): the arena with its spots and
honeypot, the agent's path so far and its position, one episode after another, ``steps + 1``
frames each (the reset and every step). GIF through Pillow, MP4 through imageio-ffmpeg's ffmpeg;
written under a temporary name and renamed when complete, stills (PNG) after it."""
from __future__ import annotations

from pathlib import Path

import imageio_ffmpeg
import matplotlib
import numpy as np
from matplotlib import animation

from experiments import plots  # sets the Agg backend
from experiments.render.video import FORMATS, still_indices, still_paths


def _writer(path: Path, fps: float):
    if path.suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
    return animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])


def write(env, obs: np.ndarray, xi: np.ndarray, path: Path, fps: float, steps: int, stills: int = 0,
          title: str = "") -> tuple[int, list[Path]]:
    """Animate episodes ``obs (T+1, n, 3)`` (positions in [..., :2]) with their ``xi (n, 3)``,
    the first ``steps`` steps of each; returns (frames written, still paths)."""
    plt = plots.plt
    path = Path(path)
    if path.suffix not in FORMATS:
        raise ValueError(f"{path}: the video must end in {' or '.join(FORMATS)}")
    episodes = obs.shape[1]
    per_episode = steps + 1
    total = episodes * per_episode
    fig, ax = plt.subplots(figsize=(5, 5.3))
    plots.spots_arena(ax, env)
    (trail,) = ax.plot([], [], color=plots.PATH_COLOURS[0], lw=1.2, label="path so far")
    (agent,) = ax.plot([], [], "o", color=plots.PATH_COLOURS[1], ms=7, label="agent")
    ax.legend(loc="upper right", fontsize=6, framealpha=0.8)
    heading = ax.set_title("episode\nxi", fontsize=9)
    fig.tight_layout()  # room for the two-line title and the axis labels

    def draw(i: int):
        b, t = divmod(i, per_episode)
        trail.set_data(obs[: t + 1, b, 0], obs[: t + 1, b, 1])
        agent.set_data(obs[t : t + 1, b, 0], obs[t : t + 1, b, 1])
        xi_text = ", ".join(f"{v:.1f}" for v in xi[b])
        heading.set_text(f"{title}episode {b + 1}/{episodes}, t = {t}/{steps}\nxi = ({xi_text})")
        return trail, agent, heading

    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        anim = animation.FuncAnimation(fig, draw, frames=total, blit=False, repeat=False)
        anim.save(tmp, writer=_writer(path, fps), dpi=100)
        tmp.replace(path)
        indices = still_indices(total, stills)
        paths = still_paths(path, indices)
        for i, p in zip(indices, paths):
            draw(i)
            fig.savefig(p, dpi=100)
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return total, paths
