"""Writing frames as a video (MP4 through imageio-ffmpeg's ffmpeg, GIF through Pillow) and a few
PNG stills, all or nothing: the video goes to a temporary name beside ``path`` and is renamed
when complete, the stills are written after it; on an error nothing new is left."""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterable, Sequence

import imageio.v2 as imageio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

FORMATS = (".mp4", ".gif")


def still_indices(total: int, count: int) -> list[int]:
    """``count`` frame indices evenly spaced over ``total`` frames, first and last included."""
    if count <= 0 or total <= 0:
        return []
    return sorted({int(round(i)) for i in np.linspace(0, total - 1, min(count, total))})


def still_paths(path: Path, indices: Sequence[int]) -> list[Path]:
    """Where the stills of ``path`` go: beside it, ``<stem>_frame<index>.png``."""
    return [path.with_name(f"{path.stem}_frame{i:05d}.png") for i in indices]


def label(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` with ``text`` on a dark strip along its top edge."""
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    try:
        font = ImageFont.load_default(size=14)
    except TypeError:  # Pillow < 10.1 has one fixed-size default font
        font = ImageFont.load_default()
    draw.rectangle([0, 0, image.width, 20], fill=(0, 0, 0))
    draw.text((6, 2), text, fill=(255, 255, 255), font=font)
    return np.asarray(image)


def write(frames: Iterable[np.ndarray], path: Path, fps: float, total: int, stills: int = 0) -> tuple[int, list[Path]]:
    """Stream ``frames`` ((H, W, 3) uint8) into ``path`` (.mp4 or .gif) at ``fps``; keep the
    ``stills`` frames of ``still_indices(total, stills)`` and write them as PNGs after the video.
    Returns (frames written, still paths)."""
    path = Path(path)
    if path.suffix not in FORMATS:
        raise ValueError(f"{path}: the video must end in {' or '.join(FORMATS)}")
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    wanted = set(still_indices(total, stills))
    kept: dict[int, np.ndarray] = {}
    count = 0
    try:
        with warnings.catch_warnings():
            # ffmpeg is started by fork + exec at the first frame; JAX's warning about forking a
            # threaded process does not apply to a child that execs at once
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            writer = (imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8)
                      if path.suffix == ".mp4" else imageio.get_writer(tmp, mode="I", duration=1000.0 / fps, loop=0))
            with writer:
                for frame in frames:
                    writer.append_data(frame)
                    if count in wanted:
                        kept[count] = frame
                    count += 1
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return count, write_stills(kept, path)


def write_stills(kept: dict[int, np.ndarray], path: Path) -> list[Path]:
    paths = still_paths(path, sorted(kept))
    for i, p in zip(sorted(kept), paths):
        Image.fromarray(kept[i]).save(p)
    return paths
