"""Named objects of a compiled MuJoCo model, looked up with errors that say what exists."""
from __future__ import annotations

import mujoco

from envs.scene_spec import SceneError

MAX_LISTED = 20  # names listed in an error message before "..."


def kind_word(kind: mujoco.mjtObj) -> str:
    """``mjOBJ_GEOM`` -> ``geom``."""
    return kind.name.removeprefix("mjOBJ_").lower()


def object_names(model: mujoco.MjModel, kind: mujoco.mjtObj, count: int) -> list[str]:
    """The names of the ``count`` objects of ``kind`` (unnamed ones left out)."""
    names = (mujoco.mj_id2name(model, kind, i) for i in range(count))
    return [n for n in names if n]


def listing(names: list[str]) -> str:
    shown = ", ".join(names[:MAX_LISTED]) + (", ..." if len(names) > MAX_LISTED else "")
    return shown or "none (no named ones)"


def object_id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str, count: int, where: str) -> int:
    """The id of the ``kind`` object ``name``; SceneError naming ``where`` and the existing names."""
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        word = kind_word(kind)
        raise SceneError(f"scene: {where}: no {word} named {name!r} in the MJCF; {word}s: "
                         f"{listing(object_names(model, kind, count))}")
    return i
