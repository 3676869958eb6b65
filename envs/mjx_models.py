"""MJX models and data templates built once per env configuration and cached on it."""
from __future__ import annotations

import jax
import mujoco
from envs.mjx_import import mjx


def put_model(mj_model: mujoco.MjModel) -> mjx.Model:
    """``mjx.put_model`` with the JAX implementation, as concrete device arrays even when
    first called inside a jit trace, so a ``functools.cached_property`` may keep it."""
    with jax.ensure_compile_time_eval():
        return mjx.put_model(mj_model, impl="jax")


def make_data(mj_model: mujoco.MjModel) -> mjx.Data:
    """``mjx.make_data`` of ``mj_model`` (JAX implementation), concrete like ``put_model``."""
    with jax.ensure_compile_time_eval():
        return mjx.make_data(mj_model, impl="jax")
