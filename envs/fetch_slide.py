"""FetchSlide: Gym's FetchSlide ported to MJX, with unknown puck-table friction.

What is modelled
----------------
A table, a puck (cylinder, radius 0.025 m, half-height 0.02 m, 2 kg as in Gym, free joint) and
a two-finger gripper, all in the project's own MJCF ``envs/assets/fetch_slide.xml``. As in
Gym's Fetch tasks the gripper is moved by a mocap body welded to it; **the Fetch arm links are
left out**: the gripper is a free-floating body (palm + two capsule fingers on slide joints with
position actuators), gravity-compensated as the arm's controller would do. Frame: z up, the table
top is the plane z = 0, "ahead" is +x, the gripper's home is (0, 0, 0.04) (its origin lies
between the fingers, half-way up them; the fingertips are then 5 mm above the table).

Action (4,), clipped to [-1, 1]:
  a[:3]  Cartesian displacement of the end-effector, ``displacement_scale`` (0.05 m) per unit per
         control step, added to the mocap target (as Gym does: the target accumulates, so in free
         space the gripper moves exactly the commanded displacement, with a short lag).
  a[3]   gripper command: finger position target = ``finger_open`` * (a[3] + 1) / 2 per finger,
         i.e. -1 closed (fingers 4 mm apart), +1 fully open (84 mm). Gym's FetchSlide blocks the
         gripper closed; the spec asks for the command, so it is live here.
Control dt 0.04 s = ``substeps`` MJX steps of dt / substeps (Gym: 20 x 2 ms; we use fewer, larger
steps because MJX cost scales with them, the MJX step count per control step is kept small).

Observation (12,): gripper position (3), gripper linear velocity (3), puck position (3), puck linear
velocity (3); positions in m (world frame), velocities in m/s (world frame, the free joints' qvel;
Gym reports velocities times dt, we keep SI units). The finger opening, the mocap target and the
goal are not observed (the spec fixes 12 numbers); they live in ``state.physics``.

Domain parameter xi (1,): the puck-table sliding friction coefficient, U(xi_low, xi_high) =
U(0.05, 0.45) by default. It reaches the physics only through the MJX model field
``geom_friction``: ``domain_model(xi)`` returns the shared model with the sliding-friction entry of
the *table* and the *puck* geoms replaced by xi, everything else the same closed-over arrays, so
``jax.vmap`` over environments batches that one field (``model_in_axes()`` is the matching
in_axes tree). MuJoCo (and MJX) combine the friction of a contacting pair by the maximum of the two
geoms (no priorities are used here); with both set to xi the puck-table pair slides with exactly xi.
The fingers have friction 1.0, so finger-puck contacts use max(1, xi) = 1 and finger-table contacts
1 for every xi <= 1: the friction of those pairs does not depend on xi in the default range.
Torsional / rolling friction do not act (condim 3).

Task reward: -||puck - goal|| (3-D, the goal lies on the table at the puck's centre height), for
the task-policy baseline. ``info["control_cost"]`` = sum of squared (clipped) actions.
``info["contact_cost"]`` = normal force between the fingers and the table in newtons, averaged
over the substeps of the control step (>= 0). With the default workspace the fingertips stay
2 mm above the table, so it is ~0 unless the workspace floor is lowered (``workspace_low``):
a gripper commanded into the table then reads hundreds of newtons (the soft weld against the
contact). ``done`` = t >= episode_length (50).

Reset: the gripper at home with fingers closed and at rest, the mocap target on it; the puck at
rest on the table, its centre uniform (by area) in the annulus ``puck_start_min_distance`` (0.06 m)
to ``puck_start_radius`` (0.1 m) around the gripper, at a uniform angle; the goal at
home + (0.4, 0) + U(-0.3, 0.3)^2 m on the table (Gym's target_offset / target_range).

Simplifications and choices where the spec is silent
----------------------------------------------------
- No arm: the mocap weld (solref 0.02 s) drags the gripper; its orientation is held fixed.
- MJX has no cylinder-box collider, so the table's collision surface is the plane of its top
  (visually a 2 m x 1.6 m table): the puck slides on an unbounded surface and cannot fall off.
- The mocap target is clipped to a workspace box (``workspace_low`` / ``workspace_high``, standing
  in for the arm's reach; z >= 0.037 keeps the fingertips above the table) and to within
  ``max_target_lead`` (0.1 m) per axis of the gripper, so a blocked gripper cannot wind up an
  unbounded weld force. Gym clips neither.
- The puck's start excludes a 0.06 m disc around the gripper so the closed fingers never start
  inside the puck (Gym instead rejects starts nearer than 0.1 m within a +/-0.1 m square).
- Solver: Newton, pyramidal cone, ``solver_iterations`` / ``ls_iterations`` (8 / 8) to bound MJX
  cost, Euler integrator, timestep dt / substeps (5 substeps of 8 ms by default).
- Known numerics at the default 8 ms step (measured): while sliding the puck rocks on MJX's
  three-point cylinder-plane contact, so its vertical velocity chatters (std ~0.05 m/s; ~0.025
  with substeps=10); a hard hit at high friction tips it briefly (centre up to ~0.031 m); it can
  pick up some yaw (not observed). Solver iterations below ~8 with more substeps let the puck
  jump off the table: keep ``solver_iterations`` >= 8.
- The MJX data after ``reset`` carries the initial qpos / qvel / mocap / ctrl; its derived fields
  (xpos, contacts, ...) are filled in by the first step (observations use qpos / qvel only).

Non-finite physics: ``step`` never raises. A non-finite action or a physics blow-up makes the
observation non-finite, which the training code detects and masks (docs/architecture.md, "One iteration");
``is_finite(state)`` says whether a state is usable. Ordinary (finite) actions do not produce
NaN (tested over random and extreme actions at both ends of the friction range).

Helpers for plots and evaluations (work on single or batched states / stacked trajectories):
``gripper_position``, ``puck_position``, ``puck_velocity``, ``goal_position``, ``puck_moved``,
``is_finite``; ``FetchSlide.reset_to(xi, puck_xy, goal_xy)`` is ``reset`` at a chosen start.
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

DEFAULT_XML = os.path.join(os.path.dirname(__file__), "assets", "fetch_slide.xml")
PUCK_HALF_HEIGHT = 0.02

# Observation layout.
GRIPPER_POS = slice(0, 3)
GRIPPER_VEL = slice(3, 6)
PUCK_POS = slice(6, 9)
PUCK_VEL = slice(9, 12)
PUCK_MOVED_TOL = 0.005  # m in (x, y): what counts as "the puck moved"


@struct.dataclass
class FetchSlidePhysics:
    """``EnvState.physics`` of FetchSlide.

    data:       the MJX simulation state (``mjx.Data``).
    goal:       (3,) goal position of the puck's centre.
    puck_start: (3,) the puck's position at reset (for ``puck_moved``).
    """

    data: Any
    goal: jax.Array
    puck_start: jax.Array


# --- plotting / evaluation helpers (single or batched states, stacked trajectories) -------
def gripper_position(state: EnvState) -> jax.Array:
    """(..., 3) gripper position in m."""
    return state.obs[..., GRIPPER_POS]


def puck_position(state: EnvState) -> jax.Array:
    """(..., 3) puck centre position in m."""
    return state.obs[..., PUCK_POS]


def puck_velocity(state: EnvState) -> jax.Array:
    """(..., 3) puck linear velocity in m/s."""
    return state.obs[..., PUCK_VEL]


def goal_position(state: EnvState) -> jax.Array:
    """(..., 3) goal of the puck's centre."""
    return state.physics.goal


def puck_moved(state: EnvState, tol: float = PUCK_MOVED_TOL) -> jax.Array:
    """(...,) bool: the puck is more than ``tol`` m (in x, y) from where it started."""
    displacement = puck_position(state)[..., :2] - state.physics.puck_start[..., :2]
    return jnp.linalg.norm(displacement, axis=-1) > tol


def is_finite(state: EnvState) -> jax.Array:
    """(...,) bool: the observation is finite (a non-finite one marks a broken episode)."""
    return jnp.all(jnp.isfinite(state.obs), axis=-1)


@dataclasses.dataclass(frozen=True)
class FetchSlide(Env):
    name: str = "fetchslide"
    # On the CPU, MJX under vmap runs ~10x slower than lax.map.
    preferred_cpu_batching = "map"
    uses_mjx = True
    episode_length: int = 50
    dt: float = 0.04
    action_limit: float = 1.0
    substeps: int = 5
    solver_iterations: int = 8
    ls_iterations: int = 8
    xi_low: float = 0.05
    xi_high: float = 0.45
    displacement_scale: float = 0.05
    finger_open: float = 0.04
    gripper_home: tuple[float, float, float] = (0.0, 0.0, 0.04)
    puck_start_radius: float = 0.1
    puck_start_min_distance: float = 0.06
    goal_offset: tuple[float, float] = (0.4, 0.0)
    goal_range: float = 0.3
    workspace_low: tuple[float, float, float] = (-0.4, -0.6, 0.037)
    workspace_high: tuple[float, float, float] = (1.0, 0.6, 0.3)
    max_target_lead: float = 0.1
    xml_path: str = DEFAULT_XML

    obs_size: int = 12
    action_size: int = 4
    xi_size: int = 1

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError(f"FetchSlide: substeps must be >= 1, got {self.substeps}")
        if not 0.0 <= self.xi_low <= self.xi_high:
            raise ValueError(
                f"FetchSlide: need 0 <= xi_low <= xi_high, got {self.xi_low}, {self.xi_high}"
            )
        if not 0.0 <= self.puck_start_min_distance <= self.puck_start_radius:
            raise ValueError(
                "FetchSlide: need 0 <= puck_start_min_distance <= puck_start_radius, got "
                f"{self.puck_start_min_distance}, {self.puck_start_radius}"
            )

    # --- model (built once per configuration, closed over by the pure functions) -------
    @functools.cached_property
    def mj_model(self) -> mujoco.MjModel:
        """The MuJoCo (CPU) model, with this configuration's time step and solver settings."""
        model = mujoco.MjModel.from_xml_path(self.xml_path)
        model.opt.timestep = self.dt / self.substeps
        model.opt.iterations = self.solver_iterations
        model.opt.ls_iterations = self.ls_iterations
        return model

    @functools.cached_property
    def _ids(self) -> dict[str, Any]:
        m = self.mj_model

        def obj(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ValueError(f"FetchSlide: {self.xml_path} has no {kind.name} named {name!r}")
            return i

        geom = functools.partial(obj, mujoco.mjtObj.mjOBJ_GEOM)
        joint = functools.partial(obj, mujoco.mjtObj.mjOBJ_JOINT)
        gripper, puck = joint("gripper"), joint("puck")
        fingers = (geom("left_finger"), geom("right_finger"))
        return {
            "table": geom("table"),
            "puck_geom": geom("puck"),
            "fingers": fingers,
            "gripper_qpos": int(m.jnt_qposadr[gripper]),
            "gripper_dof": int(m.jnt_dofadr[gripper]),
            "puck_qpos": int(m.jnt_qposadr[puck]),
            "puck_dof": int(m.jnt_dofadr[puck]),
            "finger_qpos": np.array(
                [m.jnt_qposadr[joint("left_finger")], m.jnt_qposadr[joint("right_finger")]]
            ),
        }

    @functools.cached_property
    def mjx_model(self) -> mjx.Model:
        """The shared MJX model (device arrays); per-env models differ only in geom_friction."""
        return mjx_models.put_model(self.mj_model)

    @functools.cached_property
    def _template_data(self) -> mjx.Data:
        return mjx_models.make_data(self.mj_model)

    @functools.cached_property
    def _friction_geoms(self) -> np.ndarray:
        """Geoms whose sliding friction is xi: the table and the puck."""
        return np.array([self._ids["table"], self._ids["puck_geom"]])

    @functools.cached_property
    def _contact_efc_rows(self) -> np.ndarray:
        """(ncon, rows) constraint rows of every contact slot (the layout is static in MJX)."""
        if self.mj_model.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
            raise ValueError("FetchSlide: the contact-force decoding assumes cone='pyramidal'")
        contact = self._template_data._impl.contact
        dims = np.asarray(contact.dim)
        if not np.all(dims == 3):
            raise ValueError("FetchSlide: expected condim 3 for every contact")
        return np.asarray(contact.efc_address)[:, None] + np.arange(4)[None, :]

    def _finger_table_force(self, data: mjx.Data) -> jax.Array:
        """Total normal force (N) of the finger-table contacts in ``data``."""
        contact = data._impl.contact
        table, (left, right) = self._ids["table"], self._ids["fingers"]
        g1, g2 = contact.geom[:, 0], contact.geom[:, 1]
        is_finger = lambda g: (g == left) | (g == right)  # noqa: E731
        mask = ((g1 == table) & is_finger(g2)) | ((g2 == table) & is_finger(g1))
        # Pyramidal cone, condim 3: the normal force is the sum of the four pyramid-edge forces.
        normal = jnp.sum(data._impl.efc_force[self._contact_efc_rows], axis=-1)
        return jnp.sum(jnp.where(mask, normal, 0.0))

    def domain_model(self, xi: jax.Array) -> mjx.Model:
        """The MJX model of domain xi: the shared model with table and puck sliding friction = xi.

        Only ``geom_friction`` depends on xi; vmapping this over xi batches that field alone
        (``jax.vmap(env.domain_model, out_axes=env.model_in_axes())`` checks exactly that).
        """
        model = self.mjx_model
        friction = model.geom_friction.at[self._friction_geoms, 0].set(
            jnp.asarray(xi, model.geom_friction.dtype).reshape(())
        )
        return model.replace(geom_friction=friction)

    def model_in_axes(self) -> mjx.Model:
        """in_axes / out_axes tree for a batch of ``domain_model``s: 0 on geom_friction, else None."""
        axes = jax.tree.map(lambda _: None, self.mjx_model)
        return axes.replace(geom_friction=0)

    # --- protocol -----------------------------------------------------------------------
    def sample_domain(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, (self.xi_size,), minval=self.xi_low, maxval=self.xi_high)

    def reset(self, key: jax.Array, xi: jax.Array) -> EnvState:
        angle_key, radius_key, goal_key = jax.random.split(key, 3)
        home = jnp.asarray(self.gripper_home[:2])
        angle = jax.random.uniform(angle_key, (), minval=0.0, maxval=2 * jnp.pi)
        radius = jnp.sqrt(
            jax.random.uniform(
                radius_key,
                (),
                minval=self.puck_start_min_distance**2,
                maxval=self.puck_start_radius**2,
            )
        )
        puck_xy = home + radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
        goal_xy = (
            home
            + jnp.asarray(self.goal_offset)
            + jax.random.uniform(goal_key, (2,), minval=-self.goal_range, maxval=self.goal_range)
        )
        return self.reset_to(xi, puck_xy, goal_xy)

    def reset_to(self, xi: jax.Array, puck_xy: jax.Array, goal_xy: jax.Array) -> EnvState:
        """``reset`` with the puck's start (x, y) and the goal (x, y) chosen by the caller."""
        ids = self._ids
        data = self._template_data
        home = jnp.asarray(self.gripper_home, data.qpos.dtype)
        puck = jnp.concatenate([jnp.asarray(puck_xy, data.qpos.dtype), jnp.full((1,), PUCK_HALF_HEIGHT)])
        goal = jnp.concatenate([jnp.asarray(goal_xy, data.qpos.dtype), jnp.full((1,), PUCK_HALF_HEIGHT)])
        qpos = jnp.asarray(self.mj_model.qpos0, data.qpos.dtype)
        qpos = qpos.at[ids["gripper_qpos"] : ids["gripper_qpos"] + 3].set(home)
        qpos = qpos.at[ids["puck_qpos"] : ids["puck_qpos"] + 3].set(puck)
        data = data.replace(
            qpos=qpos,
            qvel=jnp.zeros_like(data.qvel),
            ctrl=jnp.zeros_like(data.ctrl),
            mocap_pos=home[None],
        )
        xi = jnp.asarray(xi, jnp.float32).reshape((self.xi_size,))
        return EnvState.at_reset(
            self._observe(data), xi,
            physics=FetchSlidePhysics(data=data, goal=goal, puck_start=puck),
            reward=-jnp.linalg.norm(puck - goal),
        )

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        action = jnp.clip(action, -self.action_limit, self.action_limit)
        data = state.physics.data
        model = self.domain_model(state.xi)
        gq = self._ids["gripper_qpos"]
        gripper = data.qpos[gq : gq + 3]
        target = data.mocap_pos[0] + self.displacement_scale * action[:3]
        target = jnp.clip(target, gripper - self.max_target_lead, gripper + self.max_target_lead)
        target = jnp.clip(target, jnp.asarray(self.workspace_low), jnp.asarray(self.workspace_high))
        finger_target = self.finger_open * (action[3] + 1.0) / 2.0
        data = data.replace(
            mocap_pos=target[None].astype(data.mocap_pos.dtype),
            ctrl=jnp.full_like(data.ctrl, finger_target),
        )

        def substep(_, carry):
            d, force = carry
            d = mjx.step(model, d)
            return d, force + self._finger_table_force(d)

        data, force = jax.lax.fori_loop(
            0, self.substeps, substep, (data, jnp.zeros((), data.qpos.dtype))
        )
        obs = self._observe(data)
        t = state.t + 1
        return state.replace(
            obs=obs,
            reward=-jnp.linalg.norm(obs[PUCK_POS] - state.physics.goal),
            done=t >= self.episode_length,
            t=t,
            info={
                "control_cost": jnp.sum(action**2),
                "contact_cost": jnp.maximum(force / self.substeps, 0.0),
            },
            physics=state.physics.replace(data=data),
        )

    def nominal_next_obs(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The gripper's commanded motion: position + ``displacement_scale`` x the clipped
        action, at that displacement per ``dt``; the puck's part unchanged, so a residual
        model predicts the puck's whole motion and only the gripper's lag beside it."""
        displacement = self.displacement_scale * jnp.clip(action[:3], -self.action_limit, self.action_limit)
        obs = jnp.asarray(obs)
        return obs.at[GRIPPER_POS].add(displacement).at[GRIPPER_VEL].set(displacement / self.dt)

    # --- observation and helpers --------------------------------------------------------
    def _observe(self, data: mjx.Data) -> jax.Array:
        ids = self._ids
        gq, gd, pq, pd = ids["gripper_qpos"], ids["gripper_dof"], ids["puck_qpos"], ids["puck_dof"]
        return jnp.concatenate(
            [data.qpos[gq : gq + 3], data.qvel[gd : gd + 3], data.qpos[pq : pq + 3], data.qvel[pd : pd + 3]]
        ).astype(jnp.float32)

    def finger_positions(self, state: EnvState) -> jax.Array:
        """(..., 2) finger joint positions (0 closed, finger_open fully open)."""
        return state.physics.data.qpos[..., self._ids["finger_qpos"]]

    def mocap_target(self, state: EnvState) -> jax.Array:
        """(..., 3) where the mocap currently drags the gripper."""
        return state.physics.data.mocap_pos[..., 0, :]

    # The module-level helpers, also reachable from an environment instance.
    gripper_position = staticmethod(gripper_position)
    puck_position = staticmethod(puck_position)
    puck_velocity = staticmethod(puck_velocity)
    goal_position = staticmethod(goal_position)
    puck_moved = staticmethod(puck_moved)
    is_finite = staticmethod(is_finite)
