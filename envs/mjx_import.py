"""``mujoco.mjx``, imported without the two "Failed to import (mujoco_)warp" lines it prints
when its optional warp (GPU) backend is not installed; anything else it prints gets through.
The MJX envs take ``mjx`` from here so that importing the library prints nothing."""
from __future__ import annotations

import contextlib
import importlib
import io
import sys
from types import ModuleType

WARP_IMPORT_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx() -> ModuleType:
    """The ``mujoco.mjx`` module (imported once, quietly)."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            module = importlib.import_module("mujoco.mjx")
    finally:
        for line in captured.getvalue().splitlines(keepends=True):
            if not line.startswith(WARP_IMPORT_LINES):
                sys.stdout.write(line)
    return module


mjx = import_mjx()
