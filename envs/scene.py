"""SceneEnv: any MJCF as a domcur-jax environment, with xi = named MjModel fields.

Built from a ``SceneSpec`` (``envs.scene_spec``; from TOML with ``load_scene``, schema in
docs/scene.md)::

    env = envs.make("scene", scene="examples/pendulum/pendulum.toml")
    env = SceneEnv(scene_spec)

xi and the batched model
------------------------
xi (xi_size,) concatenates the unknowns in file order (``xi_labels`` names each entry); each
is drawn uniformly from its range per episode (``sample_domain``). ``domain_model(xi)`` is the
shared MJX model with exactly those entries replaced (``envs.scene_domain.apply_xi``), called
inside ``step``: under ``jax.vmap`` over episodes only the named fields are batched, and the
rest of the model is one shared copy (``model_in_axes()`` is that in_axes tree).

Action, observation, costs
--------------------------
- Action (n_actuators,) in [-1, 1] (``action_limit`` 1): the controlled actuators' ctrl is
  ``mid + half * a`` of their ctrlrange (each must have one); other actuators keep the start
  ctrl (keyframe or 0).
- Observation: qpos (all of it) and qvel (all of it) if asked, then the named sensors, float32.
  When sensors are observed the step ends with ``mjx.forward``, so sensor values describe the
  state after the step (MuJoCo's ``mj_step`` leaves sensordata of the state before its last
  integration); reset runs it too.
- One control step is ``substeps`` physics steps of the MJCF's timestep (``dt`` = both).
- ``info["control_cost"]`` = sum of squared (clipped) actions; ``info["contact_cost"]`` = the
  total normal force (N) of contacts with at least one of ``contact_geoms``, averaged over the
  substeps (0 without contact geoms). Task reward: 0 (scenes have no task).

Reset: the keyframe (or qpos0 and zero velocity), plus uniform +-``qpos_noise`` on hinge and
slide joint positions and +-``qvel_noise`` on every velocity. ``done`` at ``episode_length``.
On the CPU the env asks for the scene's ``cpu_batching`` (``lax.map`` by default: MJX under
vmap is slow there for contact-rich models; ``vmap`` suits small ones; domcur_jax.batching).
"""
from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from envs.mjx_import import mjx

from envs import mjx_models
from envs.base import Env, EnvState
from envs.mjcf_names import object_id
from envs.scene_domain import apply_xi, batched_axes, resolve_unknowns, xi_bounds
from envs.scene_spec import SceneError, SceneSpec, load_scene

Obj = mujoco.mjtObj


@struct.dataclass
class ScenePhysics:
    """``EnvState.physics`` of a scene: the MJX simulation state."""

    data: Any


@dataclasses.dataclass(frozen=True)
class SceneLayout:
    """Indices of a scene in its compiled model (static numpy arrays)."""

    actuators: np.ndarray  # controlled actuator ids
    ctrl_mid: np.ndarray
    ctrl_half: np.ndarray
    sensor_index: np.ndarray  # sensordata entries observed, in order
    contact_geoms: np.ndarray
    start_qpos: np.ndarray
    start_qvel: np.ndarray
    start_ctrl: np.ndarray
    noisy_qpos: np.ndarray  # qpos entries of hinge / slide joints


def _layout(spec: SceneSpec, m: mujoco.MjModel) -> SceneLayout:
    if spec.actuators is None:
        actuators = np.arange(m.nu)
    else:
        actuators = np.array([object_id(m, Obj.mjOBJ_ACTUATOR, a, m.nu, "[actuation] actuators")
                              for a in spec.actuators], dtype=int)
    if actuators.size == 0:
        raise SceneError("scene: [actuation]: the MJCF has no actuators to control")
    for a in actuators:
        if not m.actuator_ctrllimited[a]:
            name = mujoco.mj_id2name(m, Obj.mjOBJ_ACTUATOR, int(a)) or f"#{a}"
            raise SceneError(f"scene: [actuation]: actuator {name!r} has no ctrlrange; actions are scaled to it")
    low, high = m.actuator_ctrlrange[actuators, 0], m.actuator_ctrlrange[actuators, 1]
    sensors = [object_id(m, Obj.mjOBJ_SENSOR, s, m.nsensor, "[observation] sensors") for s in spec.sensors]
    sensor_index = np.concatenate([np.arange(m.sensor_adr[s], m.sensor_adr[s] + m.sensor_dim[s]) for s in sensors]
                                  ) if sensors else np.zeros(0, int)
    geoms = np.array([object_id(m, Obj.mjOBJ_GEOM, g, m.ngeom, "[costs] contact_geoms")
                      for g in spec.contact_geoms], dtype=int)
    if spec.keyframe is None:
        qpos, qvel, ctrl = m.qpos0.copy(), np.zeros(m.nv), np.zeros(m.nu)
    else:
        k = object_id(m, Obj.mjOBJ_KEY, spec.keyframe, m.nkey, "[reset] keyframe")
        qpos, qvel, ctrl = m.key_qpos[k].copy(), m.key_qvel[k].copy(), m.key_ctrl[k].copy()
    scalar_joints = np.flatnonzero(np.isin(m.jnt_type, (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)))
    return SceneLayout(
        actuators=actuators, ctrl_mid=(low + high) / 2, ctrl_half=(high - low) / 2, sensor_index=sensor_index,
        contact_geoms=geoms, start_qpos=qpos, start_qvel=qvel, start_ctrl=ctrl,
        noisy_qpos=m.jnt_qposadr[scalar_joints].astype(int),
    )


def _contact_rows(data: mjx.Data, cone: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows (ncon, k), mask (ncon, k)): the efc rows whose forces sum to each contact slot's
    normal force (pyramidal: all 2 (condim - 1) edges, or the one row of condim 1; elliptic:
    the first row). MJX's contact layout is static, so these are numpy."""
    contact = data._impl.contact
    dims, address = np.asarray(contact.dim), np.asarray(contact.efc_address)
    if cone == mujoco.mjtCone.mjCONE_PYRAMIDAL:
        counts = np.where(dims == 1, 1, 2 * (dims - 1))
    else:
        counts = np.ones_like(dims)
    width = int(counts.max(initial=1))
    offsets = np.arange(width)[None, :]
    mask = (offsets < counts[:, None]) & (address[:, None] >= 0)
    return np.where(mask, address[:, None] + offsets, 0), mask


@dataclasses.dataclass(frozen=True)
class SceneEnv(Env):
    scene: SceneSpec

    name = "scene"
    action_limit = 1.0
    uses_mjx = True

    @classmethod
    def from_overrides(cls, **overrides: Any) -> "SceneEnv":
        """``envs.make("scene", scene=PATH_OR_SPEC, **scene_fields)``."""
        if "scene" not in overrides:
            raise ValueError("the scene environment needs scene=PATH.toml or a SceneSpec (docs/scene.md)")
        return cls(_as_spec(overrides.pop("scene"))).replace(**overrides)

    def __post_init__(self) -> None:
        if not isinstance(self.scene, SceneSpec):
            raise TypeError(f"SceneEnv: scene must be a SceneSpec (see load_scene), got {type(self.scene).__name__}")
        self._blocks, self._layout  # resolve everything now: a bad scene fails here, not inside a trace

    def replace(self, **overrides: Any) -> "SceneEnv":
        """A copy with ``scene`` and / or fields of the SceneSpec (episode_length, substeps, ...) replaced."""
        scene = _as_spec(overrides.pop("scene", self.scene))
        known = {f.name for f in dataclasses.fields(SceneSpec)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"SceneEnv has no option(s) {unknown}; allowed: {sorted(known | {'scene'})}")
        return SceneEnv(dataclasses.replace(scene, **overrides))

    # --- sizes --------------------------------------------------------------------------
    @property
    def episode_length(self) -> int:
        return self.scene.episode_length

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep * self.scene.substeps)

    @property
    def xi_size(self) -> int:
        return self.scene.xi_size

    @property
    def action_size(self) -> int:
        return int(self._layout.actuators.size)

    @property
    def obs_size(self) -> int:
        m, s = self.mj_model, self.scene
        return int(s.qpos * m.nq + s.qvel * m.nv + self._layout.sensor_index.size)

    @property
    def preferred_cpu_batching(self) -> str:
        return self.scene.cpu_batching

    def xi_labels(self) -> tuple[str, ...]:
        return self.scene.xi_labels()

    # --- model --------------------------------------------------------------------------
    @functools.cached_property
    def mj_model(self) -> mujoco.MjModel:
        if not os.path.isfile(self.scene.mjcf):
            raise SceneError(f"scene: no MJCF file {self.scene.mjcf!r}")
        try:
            return mujoco.MjModel.from_xml_path(self.scene.mjcf)
        except ValueError as error:
            raise SceneError(f"scene: MuJoCo cannot load {self.scene.mjcf}: {error}") from None

    @functools.cached_property
    def mjx_model(self) -> mjx.Model:
        return mjx_models.put_model(self.mj_model)

    @functools.cached_property
    def _template_data(self) -> mjx.Data:
        return mjx_models.make_data(self.mj_model)

    @functools.cached_property
    def _blocks(self):
        return resolve_unknowns(self.scene.unknowns, self.mjx_model, self.mj_model)

    @functools.cached_property
    def _layout(self) -> SceneLayout:
        return _layout(self.scene, self.mj_model)

    @functools.cached_property
    def _contacts(self) -> tuple[np.ndarray, np.ndarray]:
        return _contact_rows(self._template_data, int(self.mj_model.opt.cone))

    def domain_model(self, xi: jax.Array) -> mjx.Model:
        """The MJX model of domain xi: the named entries set, everything else shared."""
        return apply_xi(self.mjx_model, self._blocks, jnp.asarray(xi).reshape((self.xi_size,)))

    def model_in_axes(self) -> mjx.Model:
        """in_axes / out_axes tree of a batch of ``domain_model``s: 0 on the unknowns' fields only."""
        return batched_axes(self.mjx_model, self._blocks)

    # --- protocol -----------------------------------------------------------------------
    def sample_domain(self, key: jax.Array) -> jax.Array:
        low, high = xi_bounds(self._blocks)
        return jax.random.uniform(key, (self.xi_size,), minval=low, maxval=high)

    def reset(self, key: jax.Array, xi: jax.Array) -> EnvState:
        lay, data = self._layout, self._template_data
        pos_key, vel_key = jax.random.split(key)
        qpos = jnp.asarray(lay.start_qpos, data.qpos.dtype)
        qpos = qpos.at[lay.noisy_qpos].add(self.scene.qpos_noise * jax.random.uniform(
            pos_key, lay.noisy_qpos.shape, minval=-1.0, maxval=1.0))
        qvel = jnp.asarray(lay.start_qvel, data.qvel.dtype) + self.scene.qvel_noise * jax.random.uniform(
            vel_key, data.qvel.shape, minval=-1.0, maxval=1.0)
        data = data.replace(qpos=qpos, qvel=qvel, ctrl=jnp.asarray(lay.start_ctrl, data.ctrl.dtype))
        xi = jnp.asarray(xi, jnp.float32).reshape((self.xi_size,))
        if self.scene.sensors:
            data = mjx.forward(self.domain_model(xi), data)
        return EnvState.at_reset(self._observe(data), xi, physics=ScenePhysics(data=data))

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        lay = self._layout
        action = jnp.clip(action, -self.action_limit, self.action_limit)
        model = self.domain_model(state.xi)
        data = state.physics.data
        ctrl = jnp.asarray(lay.ctrl_mid) + jnp.asarray(lay.ctrl_half) * action
        data = data.replace(ctrl=data.ctrl.at[lay.actuators].set(ctrl.astype(data.ctrl.dtype)))

        def substep(_, carry):
            d, force = carry
            d = mjx.step(model, d)
            return d, force + self._contact_force(d)

        data, force = jax.lax.fori_loop(0, self.scene.substeps, substep, (data, jnp.zeros((), data.qpos.dtype)))
        if self.scene.sensors:
            data = mjx.forward(model, data)
        t = state.t + 1
        return state.replace(
            obs=self._observe(data),
            reward=jnp.zeros((), jnp.float32),
            done=t >= self.episode_length,
            t=t,
            info={"control_cost": jnp.sum(action**2),
                  "contact_cost": jnp.maximum(force / self.scene.substeps, 0.0)},
            physics=state.physics.replace(data=data),
        )

    # --- helpers ------------------------------------------------------------------------
    def _observe(self, data: mjx.Data) -> jax.Array:
        parts = []
        if self.scene.qpos:
            parts.append(data.qpos)
        if self.scene.qvel:
            parts.append(data.qvel)
        if self.scene.sensors:
            parts.append(data.sensordata[self._layout.sensor_index])
        return jnp.concatenate(parts).astype(jnp.float32)

    def _contact_force(self, data: mjx.Data) -> jax.Array:
        """Total normal force (N) of the contacts that touch a contact geom."""
        geoms = self._layout.contact_geoms
        if geoms.size == 0 or self._contacts[0].shape[0] == 0:
            return jnp.zeros((), data.qpos.dtype)
        rows, mask = self._contacts
        contact = data._impl.contact
        touches = jnp.any(jnp.isin(contact.geom, jnp.asarray(geoms)), axis=-1)
        normal = jnp.sum(jnp.where(mask, data._impl.efc_force[rows], 0.0), axis=-1)
        return jnp.sum(jnp.where(touches, normal, 0.0))

    def is_finite(self, state: EnvState) -> jax.Array:
        """(...,) bool: the observation is finite."""
        return jnp.all(jnp.isfinite(state.obs), axis=-1)


def _as_spec(scene: Any) -> SceneSpec:
    if isinstance(scene, SceneSpec):
        return scene
    if isinstance(scene, (str, os.PathLike)):
        return load_scene(scene)
    raise TypeError(f"scene must be a path to a scene TOML or a SceneSpec, got {type(scene).__name__}")
