"""PandaFindBox: the paper's Box setup in MJX.

What is modelled
----------------
A Franka Emika Panda (7 revolute joints) bolted to a table top at the origin, and a heavy
0.2 m cube lying on the table at an unknown (x, y) = ξ ~ U(0.5, 0.7) × U(-0.4, 0.4) m. The
arm is driven by desired joint accelerations through a compliant joint impedance
controller; when it touches the box (or the table) the achieved motion departs from the
commanded one, and that difference is the only trace of ξ in the state. The box is not
observed: obs = (q, q̇) ∈ R^14.

The MJCF (``assets/panda_findbox.xml``) is this project's own, built from Franka's
published modified-DH kinematics, joint position and torque limits and the published
identified link masses (see the comment at the top of the XML). Collision geometry is
capsules for the robot, a box for the box and a plane for the table.

Controller (one control step of ``dt`` = 0.02 s, ``substeps`` physics steps of dt/substeps)
----------------------------------------------------------------------------------------
1. The action is clipped to ``[-action_limit, action_limit]`` rad/s². ``action_limit`` = 5
   is below Franka's published joint-acceleration limits (7.5–20 rad/s²) and enough to
   cross the workspace within the 5 s episode (a joint reaches 2 rad/s in 0.4 s).
2. Limit shaping (silent in the spec; needed so that "joint limits hold" without relying on
   the soft joint-limit constraint): the acceleration is further clipped so that the
   commanded velocity q̇ + a·dt stays within Franka's velocity limits (2.175 / 2.61 rad/s)
   and within the speed from which the joint can still stop, decelerating at
   ``limit_brake`` × ``action_limit``, before ``limit_margin`` rad inside its position
   limit: |v| ≤ sqrt(2·a_brake·distance). The result is clipped to ``action_limit`` again,
   so near a limit at speed the MJCF joint range (limited="true") does the rest. The
   shaping is a deterministic function of (q, q̇, action), so transitions stay Markov.
3. The reference is integrated from the *current* state over the control step, the way
   the simulator integrates (semi-implicit Euler, substep h = dt / substeps):
   q_ref(τ) = q + q̇·τ + ½·a·τ·(τ + h), q̇_ref(τ) = q̇ + a·τ at τ = k·h of each substep k,
   so free motion under the feed-forward below follows it exactly (the spec's continuous
   q + q̇·dt + ½·a·dt² differs by a·dt²/(2n), which the PD would fight every step).
   ``nominal_next_obs`` is its end, (q + q̇·dt + (n+1)/(2n)·a·dt², q̇ + a·dt). Because the
   reference restarts from the measured state every control step, tracking errors never
   accumulate across steps: the arm is compliant (a push into the box yields, it does not
   wind up).
4. Torque per substep: τ = Kp(q_ref − q) + Kd(q̇_ref − q̇) + qfrc_bias + M(q)·a, clipped to
   the torque limits (±87 N m joints 1–4, ±12 N m joints 5–7; also the motors' ctrlrange).
   qfrc_bias is MJX's gravity + Coriolis/centrifugal term at the substep's state (so the
   compensation is exact for the model), M(q)·a is the feed-forward (``feedforward=True``,
   on by default; without it low gains would track poorly everywhere and contact would be
   hard to tell from plain lag). Gains are about a tenth of Franka's example joint
   impedance gains ("low-gain"): Kp = (60, 60, 60, 60, 25, 15, 5) N m/rad,
   Kd = (8, 8, 8, 8, 3, 2, 1) N m s/rad. In free space the arm then ends each step at
   ``nominal_next_obs`` up to float round-off (~1e-6 of the state change); in contact the
   feed-forward and the low-gain PD give a bounded push (measured: ~10 N pressing on the
   box top at full command, ~100 N for one step at impact).
5. Each substep is one MJX step split open (fwd_position, fwd_velocity, control from the
   freshly computed bias and mass matrix, fwd_actuation, fwd_acceleration, constraint
   solve, semi-implicit Euler), i.e. exactly ``mjx.step`` with the controller inside.

Choices where the spec is silent
--------------------------------
- Box: infinitely heavy — the limit of "mass large enough that the compliant arm barely
  moves it". It is a MuJoCo mocap body standing on the table, placed at reset through
  ``mjx.Data.mocap_pos`` = (ξ_x, ξ_y, 0.1), so it stays exactly at ξ for the whole episode.
  A free box would share the constraint solver with the arm through its resting contacts,
  and solver round-off would make contact-free arm transitions depend on ξ; with the mocap
  box they are bitwise independent of ξ (docs/tuning.md#findbox). No MJX model field is batched: ξ lives entirely in
  the state (``mjx.Data``), so plain ``jax.vmap`` / ``jax.lax.map`` over (key, ξ) batches it.
- Table: the plane z = 0 (the robot's mounting surface); it collides as an infinite plane.
- No self-collision (robot geoms only touch box and table); links 0–2, the upper arm
  tube and the elbow geoms cannot reach the box or table and carry mass only. Hand: a closed Franka Hand made
  of two capsules (palm, fingers); no gripper actuation.
- Inertia: published link masses spread uniformly over each link's capsules, so centres of
  mass and inertia tensors come from the capsule geometry, not the identified tensors.
  Armature 0.1 kg m² per joint (reflected motor inertia; not published). No joint friction.
- Start state: ``q_init`` (default Franka's "ready" pose q = (0, −π/4, 0, −3π/4, 0, π/2, π/4),
  tool centre point at (0.307, 0, 0.487); the presets start beside the box range at box
  height), q̇ = 0. ``init_noise`` (rad, default 0) adds Gaussian noise to it using the reset key.
- control_cost: Σ a² of the clipped action (before limit shaping), in (rad/s²)².
- contact_cost: Euclidean norm of each robot–box and robot–table contact force (normal
  and friction, N), summed over contacts and averaged over the substeps of the step.
  ``info["box_contact_force"]`` is the robot–box part alone (what "touched the box"
  means in summaries). Last-substep values: ``contact_forces(state)``.
- reward = 0 (no task); done = t ≥ episode_length.
- Non-finite physics is not repaired or hidden: the state is returned as MJX computes it
  and the training code masks such episodes (docs/architecture.md, "One iteration"). Ordinary (clipped) actions
  never produce NaN.
- Solver: Newton, ``solver_iterations`` = 3, ``ls_iterations`` = 4 (within 1e-5 rad of 6 / 8
  while pushing on box or table), pyramidal cones, dense Jacobian; ``substeps`` = 4 (physics
  dt 5 ms; 2 substeps drift ~8e-3 rad from 4 over a 2 s free motion).
- Collision pairs: only the robot geoms in ``colliding_geoms`` (default: forearm, wrist,
  flange and hand, and the forearm side of link 4) against box and table; the elbow geoms
  cannot reach either and carry mass only (12 pairs instead of 16).

CPU performance: batch this env with ``lax.map`` on the CPU (``preferred_cpu_batching``; ``vmap``
is over 10x slower there), and run it with XLA:CPU's fusion emitters off (``uses_mjx``: the
command-line tools set ``domcur_jax.xla_cpu.MJX_FLAGS``), without which a rollout of smooth
motions runs up to ~100x slower.

Helpers for plotting and analysis: ``ee_position(state)`` (tool centre point, world, m),
``box_position(state)``, ``box_half_size``, ``contact_forces(state)``,
``nominal_next_obs(obs, action)`` (the (q, q̇) the step will aim for).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from envs.mjx_import import mjx

from envs import mjx_models
from envs.base import Env, EnvState

ASSET_PATH = Path(__file__).parent / "assets" / "panda_findbox.xml"

NUM_JOINTS = 7
READY_POSE = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
# Franka's published joint velocity limits (rad/s).
JOINT_VELOCITY_LIMITS = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
BOX_HALF_SIZE = 0.1
ROBOT_GEOMS = (
    "link3_elbow", "link4_joint", "link4_arm", "link5_forearm", "link6_wrist",
    "link7_flange", "hand_palm", "hand_fingers",
)
# The robot geoms that can reach the table or a box anywhere in the box range. The elbow
# geoms stay >= 3.5 cm clear over the whole joint range (sampled and locally minimised;
# tests/test_panda_findbox.py checks it), so they need no collision pairs.
REACHING_GEOMS = ROBOT_GEOMS[2:]


@dataclasses.dataclass(frozen=True)
class PandaFindBox(Env):
    name: str = "findbox"
    # On the CPU, MJX under vmap runs ~10x slower than lax.map.
    preferred_cpu_batching = "map"
    uses_mjx = True
    episode_length: int = 250
    dt: float = 0.02
    action_limit: float = 5.0  # rad/s², desired joint acceleration clip
    substeps: int = 4
    kp: tuple[float, ...] = (60.0, 60.0, 60.0, 60.0, 25.0, 15.0, 5.0)
    kd: tuple[float, ...] = (8.0, 8.0, 8.0, 8.0, 3.0, 2.0, 1.0)
    feedforward: bool = True
    limit_margin: float = 0.02  # rad inside the joint range where the shaping stops the joint
    limit_brake: float = 0.5  # fraction of action_limit the shaping plans to brake with
    box_x_range: tuple[float, float] = (0.5, 0.7)
    box_y_range: tuple[float, float] = (-0.4, 0.4)
    q_init: tuple[float, ...] = READY_POSE
    init_noise: float = 0.0
    # Newton iterations: 3 / 4 stay within 1e-5 rad of 6 / 8 while pushing on the box or the
    # table (tests/test_panda_findbox.py states the tolerances).
    solver_iterations: int = 3
    ls_iterations: int = 4
    # Robot geoms given collision pairs with box and table; the others only carry mass.
    colliding_geoms: tuple[str, ...] = REACHING_GEOMS

    obs_size: int = 14
    action_size: int = 7
    xi_size: int = 2

    # --- construction -----------------------------------------------------------------
    def __post_init__(self) -> None:
        for field in ("kp", "kd", "q_init"):
            if len(getattr(self, field)) != NUM_JOINTS:
                raise ValueError(f"{field} needs {NUM_JOINTS} values, got {getattr(self, field)}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps}")
        for field in ("box_x_range", "box_y_range"):
            low, high = getattr(self, field)
            if not low <= high:
                raise ValueError(f"{field} must be (low, high) with low <= high, got {(low, high)}")
        if self.dt <= 0 or self.action_limit <= 0:
            raise ValueError("dt and action_limit must be positive")

        object.__setattr__(self, "colliding_geoms", tuple(self.colliding_geoms))  # JSON gives lists
        mj_model = self.mj_model  # built here, so a bad configuration fails at construction
        _check_contact_layout(mj_model)
        if mj_model.nq != NUM_JOINTS or mj_model.nv != NUM_JOINTS or mj_model.nmocap != 1:
            raise ValueError("panda_findbox.xml must hold the 7 arm joints and one mocap box only")

    # --- the compiled model and its constants (built once per configuration) ------------
    @functools.cached_property
    def mj_model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (CPU) with this configuration's step and solver settings."""
        mj_model = mujoco.MjModel.from_xml_path(str(ASSET_PATH))
        mj_model.opt.timestep = self.dt / self.substeps
        mj_model.opt.iterations = self.solver_iterations
        mj_model.opt.ls_iterations = self.ls_iterations
        _set_colliding(mj_model, self.colliding_geoms)
        return mj_model

    @functools.cached_property
    def mjx_model(self) -> mjx.Model:
        return mjx_models.put_model(self.mj_model)

    @functools.cached_property
    def _robot_geom(self) -> np.ndarray:
        """(ngeom,) bool: the geoms that belong to the robot."""
        mask = np.zeros(self.mj_model.ngeom, bool)
        mask[[self.mj_model.geom(n).id for n in ROBOT_GEOMS]] = True
        return mask

    @functools.cached_property
    def _table_geom(self) -> int:
        return self.mj_model.geom("table").id

    @functools.cached_property
    def _box_geom(self) -> int:
        return self.mj_model.geom("box").id

    @functools.cached_property
    def _ee_site(self) -> int:
        return self.mj_model.site("ee").id

    @functools.cached_property
    def _joint_range(self) -> np.ndarray:
        return np.array(self.mj_model.jnt_range[:NUM_JOINTS], np.float32)

    @functools.cached_property
    def _torque_limit(self) -> np.ndarray:
        return np.array(self.mj_model.actuator_ctrlrange[:, 1], np.float32)

    # --- public helpers -----------------------------------------------------------------
    @property
    def box_half_size(self) -> float:
        return BOX_HALF_SIZE

    @property
    def joint_range(self) -> np.ndarray:
        """(7, 2) joint position limits, rad."""
        return self._joint_range.copy()

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.array(JOINT_VELOCITY_LIMITS, np.float32)

    @property
    def torque_limit(self) -> np.ndarray:
        return self._torque_limit.copy()

    def ee_position(self, state: EnvState) -> jax.Array:
        """(3,) world position of the tool centre point (hand, 0.1034 m past the flange)."""
        data = mjx.kinematics(self.mjx_model, state.physics)
        return data.site_xpos[self._ee_site]

    def ee_position_at(self, q: jax.Array) -> jax.Array:
        """(3,) tool-centre-point position for joint positions ``q (7,)`` (forward kinematics
        only), e.g. to draw end-effector paths from recorded observations."""
        data = mjx.make_data(self.mjx_model).replace(qpos=q)
        return mjx.kinematics(self.mjx_model, data).site_xpos[self._ee_site]

    def box_position(self, state: EnvState) -> jax.Array:
        """(3,) world position of the box centre: (ξ_x, ξ_y, box_half_size)."""
        return state.physics.mocap_pos[0]

    def contact_forces(self, state: EnvState) -> tuple[jax.Array, jax.Array]:
        """(robot–box, robot–table) summed contact-force norms (N) of the last substep."""
        return self._contact_forces(state.physics)

    def nominal_next_obs(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Where the controller sends the arm in the coming step: the commanded acceleration
        integrated as the simulator integrates (semi-implicit Euler over ``substeps``), so
        q' = q + q̇·dt + (n+1)/(2n)·a·dt² and q̇' = q̇ + a·dt. Free motion arrives there up to
        the low-gain tracking error; contact is what makes s' depart from it."""
        q, qd = obs[:NUM_JOINTS], obs[NUM_JOINTS:]
        a = self._shape_acceleration(q, qd, self._clip_action(action))
        n = self.substeps
        return jnp.concatenate([q + qd * self.dt + (n + 1) / (2 * n) * a * self.dt**2, qd + a * self.dt])

    # --- protocol -------------------------------------------------------------------
    def sample_domain(self, key: jax.Array) -> jax.Array:
        low = jnp.array([self.box_x_range[0], self.box_y_range[0]])
        high = jnp.array([self.box_x_range[1], self.box_y_range[1]])
        return jax.random.uniform(key, (self.xi_size,), minval=low, maxval=high)

    def reset(self, key: jax.Array, xi: jax.Array) -> EnvState:
        q0 = jnp.asarray(self.q_init, jnp.float32)
        if self.init_noise > 0:
            q0 = q0 + self.init_noise * jax.random.normal(key, (NUM_JOINTS,))
        q0 = jnp.clip(q0, self._joint_range[:, 0], self._joint_range[:, 1])
        box_z = jnp.full((1,), BOX_HALF_SIZE, jnp.float32)
        box_pos = jnp.concatenate([xi.astype(jnp.float32), box_z])
        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=q0, mocap_pos=box_pos[None])
        return EnvState.at_reset(
            jnp.concatenate([q0, jnp.zeros(NUM_JOINTS)]), xi, physics=data, extra_info=("box_contact_force",)
        )

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        m = self.mjx_model
        data = state.physics
        q0, qd0 = data.qpos, data.qvel
        action = self._clip_action(action)
        accel = self._shape_acceleration(q0, qd0, action)
        h = self.dt / self.substeps
        kp = jnp.asarray(self.kp, jnp.float32)
        kd = jnp.asarray(self.kd, jnp.float32)

        def substep(d: mjx.Data, k: jax.Array) -> tuple[mjx.Data, jax.Array]:
            tau = k * h
            q_ref = q0 + qd0 * tau + 0.5 * accel * tau * (tau + h)  # semi-implicit Euler's own integral
            qd_ref = qd0 + accel * tau
            d = mjx.fwd_position(m, d)
            d = mjx.fwd_velocity(m, d)
            torque = kp * (q_ref - d.qpos) + kd * (qd_ref - d.qvel) + d.qfrc_bias
            if self.feedforward:
                torque = torque + mjx.mul_m(m, d, accel)
            torque = jnp.clip(torque, -self._torque_limit, self._torque_limit)
            d = d.replace(ctrl=torque)
            d = mjx.fwd_actuation(m, d)
            d = mjx.fwd_acceleration(m, d)
            d = mjx.solve(m, d)
            d = mjx.euler(m, d)
            return d, jnp.stack(self._contact_forces(d))

        data, contact = jax.lax.scan(substep, data, jnp.arange(self.substeps, dtype=jnp.float32))
        box_force, table_force = jnp.mean(contact, axis=0)
        t = state.t + 1
        return state.replace(
            obs=jnp.concatenate([data.qpos, data.qvel]),
            reward=jnp.zeros(()),
            done=t >= self.episode_length,
            t=t,
            info={
                "control_cost": jnp.sum(action**2),
                "contact_cost": box_force + table_force,
                "box_contact_force": box_force,
            },
            physics=data,
        )

    # --- internals --------------------------------------------------------------------
    def _clip_action(self, action: jax.Array) -> jax.Array:
        return jnp.clip(action, -self.action_limit, self.action_limit)

    def _shape_acceleration(self, q: jax.Array, qd: jax.Array, accel: jax.Array) -> jax.Array:
        """Clip ``accel`` so the commanded velocity respects velocity limits and braking room."""
        brake = self.limit_brake * self.action_limit
        room_up = jnp.maximum(self._joint_range[:, 1] - self.limit_margin - q, 0.0)
        room_down = jnp.maximum(q - self._joint_range[:, 0] - self.limit_margin, 0.0)
        vmax = jnp.asarray(JOINT_VELOCITY_LIMITS, jnp.float32)
        v_up = jnp.minimum(vmax, jnp.sqrt(2.0 * brake * room_up))
        v_down = jnp.minimum(vmax, jnp.sqrt(2.0 * brake * room_down))
        accel = jnp.clip(accel, (-v_down - qd) / self.dt, (v_up - qd) / self.dt)
        return self._clip_action(accel)

    def _contact_forces(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """Summed force norms (N) of robot–box and robot–table contacts in ``d``."""
        contact = d._impl.contact
        if contact.dim.size == 0:
            return jnp.zeros(()), jnp.zeros(())
        # Pyramidal cone, condim 3 (asserted by the XML defaults): 4 rows per contact.
        rows = contact.efc_address[:, None] + np.arange(4)[None]
        pyramid = d._impl.efc_force[rows]
        normal = pyramid.sum(-1)
        t1 = (pyramid[:, 0] - pyramid[:, 1]) * contact.friction[:, 0]
        t2 = (pyramid[:, 2] - pyramid[:, 3]) * contact.friction[:, 1]
        norm = jnp.sqrt(normal**2 + t1**2 + t2**2)
        g1, g2 = contact.geom[:, 0], contact.geom[:, 1]
        robot = jnp.asarray(self._robot_geom)
        involves_robot = robot[g1] | robot[g2]
        with_box = involves_robot & ((g1 == self._box_geom) | (g2 == self._box_geom))
        with_table = involves_robot & ((g1 == self._table_geom) | (g2 == self._table_geom))
        return jnp.sum(jnp.where(with_box, norm, 0.0)), jnp.sum(jnp.where(with_table, norm, 0.0))


def _set_colliding(mj_model: mujoco.MjModel, colliding: tuple[str, ...]) -> None:
    """Switch off the collision bits of the robot geoms not in ``colliding``."""
    unknown = sorted(set(colliding) - set(ROBOT_GEOMS))
    if unknown:
        raise ValueError(f"colliding_geoms: {unknown} are not robot geoms {ROBOT_GEOMS}")
    for name in set(ROBOT_GEOMS) - set(colliding):
        geom = mj_model.geom(name).id
        mj_model.geom_contype[geom] = mj_model.geom_conaffinity[geom] = 0


def _check_contact_layout(mj_model: mujoco.MjModel) -> None:
    if mj_model.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL or np.any(mj_model.geom_condim != 3):
        raise ValueError("panda_findbox.xml must use pyramidal cones and condim 3 everywhere")


__all__ = ["PandaFindBox", "BOX_HALF_SIZE", "READY_POSE", "JOINT_VELOCITY_LIMITS", "ROBOT_GEOMS", "REACHING_GEOMS"]
