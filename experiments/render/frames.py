"""MuJoCo frames of replayed MJX episodes (findbox, fetchslide, scene envs).

``recorder(env)`` is the ``record`` of ``make_collect``: what a frame needs of one env state
(qpos, mocap pose, the goal of fetchslide). ``MujocoFrames(env)`` poses a copy of the env's
CPU MjModel / MjData from one recorded step and the episode's xi, runs ``mj_forward`` and
renders it offscreen (``mujoco.Renderer``; the GL backend is ``gl_backend``'s).

xi reaches the picture where it is geometry or state: the findbox box is a mocap body (its
recorded mocap_pos is xi); an env with ``domain_model`` / ``model_in_axes`` (fetchslide's
friction, a scene's unknowns) gets the MjModel fields that depend on xi copied from
``domain_model(xi)``, so a scene whose unknown is a size or a position is drawn as simulated.
Import mujoco only after ``gl_backend.choose()``.
"""
from __future__ import annotations

import copy
import dataclasses
from typing import Any, Callable, Iterator

import numpy as np


@dataclasses.dataclass(frozen=True)
class Camera:
    """A free camera: looks at ``lookat`` from ``distance`` m, azimuth / elevation in degrees
    (azimuth 0 looks along +x, 90 along +y; negative elevation looks down)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float


# Chosen by looking at stills: the whole arm and the box range (findbox); gripper, puck and the
# goal region ahead of them (fetchslide). Other envs: their first MJCF camera, else MuJoCo's
# default free camera over the whole model.
# Geoms not drawn: fetchslide's collision plane lies exactly on the visual table's top, and the
# two would flicker through each other (z-fighting).
HIDDEN_GEOMS = {"fetchslide": ("table",)}
CAMERAS = {
    "findbox": Camera(lookat=(0.35, 0.0, 0.25), distance=2.1, azimuth=145.0, elevation=-28.0),
    "fetchslide": Camera(lookat=(0.3, 0.0, 0.0), distance=1.4, azimuth=-20.0, elevation=-60.0),
}


def _mjx_data(state: Any) -> Any:
    """The mjx.Data of an env state: findbox keeps it as the physics, the others in physics.data."""
    physics = state.physics
    return getattr(physics, "data", physics)


def recorder(env: Any) -> Callable[[Any], dict]:
    """``record(state) -> dict`` of jax arrays, what ``MujocoFrames.render`` reads."""

    def record(state: Any) -> dict:
        data = _mjx_data(state)
        out = {"qpos": data.qpos, "mocap_pos": data.mocap_pos, "mocap_quat": data.mocap_quat}
        if env.name == "fetchslide":
            out["goal"] = state.physics.goal  # drawn as the goal site, which the env keeps in its state
        return out

    return record


class MujocoFrames:
    """Offscreen frames of one env: ``render(step, xi)`` for a recorded step of an episode."""

    def __init__(self, env: Any, width: int = 640, height: int = 480):
        import mujoco  # not at the top: mujoco reads MUJOCO_GL at import, after gl_backend.choose()

        self.env = env
        self.model = copy.deepcopy(env.mj_model)  # posed per episode; the env's own stays as it is
        self.model.vis.global_.offwidth = max(width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(height, self.model.vis.global_.offheight)
        for name in HIDDEN_GEOMS.get(env.name, ()):
            self.model.geom_rgba[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name), 3] = 0.0
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.camera = self._camera()
        self._xi_fields = self._domain_fields()
        self._goal_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "goal")

    def _camera(self) -> Any:
        import mujoco  # not at the top: mujoco reads MUJOCO_GL at import, after gl_backend.choose()

        camera = mujoco.MjvCamera()
        chosen = CAMERAS.get(self.env.name)
        if chosen is None and self.model.ncam > 0:
            camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            camera.fixedcamid = 0
            return camera
        mujoco.mjv_defaultFreeCamera(self.model, camera)
        if chosen is not None:
            camera.lookat[:] = chosen.lookat
            camera.distance, camera.azimuth, camera.elevation = chosen.distance, chosen.azimuth, chosen.elevation
        return camera

    def _domain_fields(self) -> list[str]:
        """The model fields that depend on xi (batched in ``model_in_axes``); [] without a domain model."""
        if not hasattr(self.env, "model_in_axes"):
            return []
        axes, model = self.env.model_in_axes(), self.env.mjx_model
        # array fields whose axis is 0 (the others are None there; static fields keep their own
        # value in the axes tree: numpy arrays, or counts such as nq, which may be 0)
        return [f.name for f in dataclasses.fields(axes)
                if type(getattr(axes, f.name)) is int and getattr(axes, f.name) == 0
                and hasattr(getattr(model, f.name), "shape")]

    def set_domain(self, xi: np.ndarray) -> None:
        """Write the episode's xi into the model's xi-dependent fields."""
        if not self._xi_fields:
            return
        domain = self.env.domain_model(np.asarray(xi))
        for name in self._xi_fields:
            getattr(self.model, name)[...] = np.asarray(getattr(domain, name))

    def render(self, step: dict) -> np.ndarray:
        """(height, width, 3) uint8 frame of one recorded step (numpy arrays of ``recorder``'s keys)."""
        import mujoco  # not at the top: mujoco reads MUJOCO_GL at import, after gl_backend.choose()

        self.data.qpos[:] = step["qpos"]
        if self.model.nmocap:
            self.data.mocap_pos[:] = step["mocap_pos"]
            self.data.mocap_quat[:] = step["mocap_quat"]
        if "goal" in step and self._goal_site >= 0:
            self.model.site_pos[self._goal_site, :2] = step["goal"][:2]
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render()

    def episode(self, recorded: dict, b: int, xi: np.ndarray, steps: int) -> Iterator[np.ndarray]:
        """Frames of episode ``b`` of ``recorded`` ((T+1, B, ...) arrays): its reset state and
        its first ``steps`` steps, ``steps + 1`` frames."""
        self.set_domain(xi)
        for t in range(steps + 1):
            yield self.render({k: np.asarray(v[t, b]) for k, v in recorded.items()})

    def close(self) -> None:
        self.renderer.close()
