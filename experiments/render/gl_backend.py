"""The OpenGL backend of MuJoCo's offscreen renderer (``MUJOCO_GL``), picked before mujoco loads.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported: ``egl`` (headless; the GPU's
driver, or Mesa's llvmpipe software renderer on a CPU), ``osmesa`` (Mesa's software
renderer, CPU only) or ``glfw`` (needs a display). Left unset, ``choose()`` sets ``egl`` where
a libEGL can be loaded, else ``osmesa`` where libOSMesa can: EGL first because it is the one
that uses a GPU, and Mesa's EGL also renders on a CPU. ``probe()`` renders one tiny frame and
turns any failure into one line that says what to install.
"""
from __future__ import annotations

import ctypes.util
import os
import sys
import warnings

HINT = ("install libegl1 and libegl-mesa0 (EGL: a GPU, or Mesa's CPU renderer) or libosmesa6 (CPU), "
        "and set MUJOCO_GL=egl|osmesa")
# Library name (ctypes.util.find_library) of each backend choose() may pick, in order.
CANDIDATES = (("egl", "EGL"), ("osmesa", "OSMesa"))


class NoGL(Exception):
    """No OpenGL backend can render here; the message is one line and names the fix."""


def choose() -> str | None:
    """``MUJOCO_GL`` if set; otherwise set it to the first loadable candidate and return that
    (None when there is none). Has no effect once mujoco is imported: call it first."""
    given = os.environ.get("MUJOCO_GL")
    if given:
        return given
    for backend, library in CANDIDATES:
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}"[:160]


def probe() -> str:
    """Render a 16 x 16 frame of an empty model; returns the backend MuJoCo loaded (the module
    of its GLContext, e.g. 'egl'). Raises NoGL with one line when that fails."""
    imported_before = "mujoco" in sys.modules  # then MUJOCO_GL was read already, maybe unset
    backend = choose()
    if backend is None:
        raise NoGL(f"no OpenGL backend for MuJoCo rendering (neither libEGL nor libOSMesa found): {HINT}")
    try:
        import mujoco  # here, after choose(): mujoco reads MUJOCO_GL at import
    except RuntimeError as error:  # mujoco refuses an unknown MUJOCO_GL at import
        raise NoGL(f"MUJOCO_GL={backend!r} is not a MuJoCo GL backend ({_first_line(error)}); {HINT}") from None
    loaded = getattr(mujoco, "GLContext", None)
    loaded = loaded.__module__.rsplit(".", 1)[-1] if loaded is not None else backend
    try:
        with warnings.catch_warnings():  # glfw warns on stderr before it fails; the error says it
            warnings.simplefilter("ignore")
            model = mujoco.MjModel.from_xml_string("<mujoco/>")
            renderer = mujoco.Renderer(model, 16, 16)
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
            renderer.close()
    except Exception as error:  # a missing library or context surfaces as many exception types
        where = f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}"
        if imported_before and loaded != backend:
            where += f" (mujoco was imported before it was set and loaded {loaded!r})"
        raise NoGL(f"no OpenGL backend for MuJoCo rendering: {where} failed ({_first_line(error)}); {HINT}") from None
    return loaded
