"""The findbox arm's data collectors (paper §IV-C): joint-space PD laws toward inverse-kinematics
solutions of Cartesian targets, on ``collectors``' batched controller rollout.

``collect_random_reach`` reach a random point of the box's range (``reach_targets`` says which).
``collect_box_reach``    the reference policy: knows xi and reaches into the box's top face.
``collect_sweep``        xi-blind: the hand sweeps across the box range at box height
                         (``sweep_paths`` says how), so that most episodes run into the box once.

Reaching (findbox): ``solve_ik`` runs damped least-squares steps (position only, from the start
pose, clipped to the joint range) on MuJoCo's host kinematics of the env's model (see its
docstring for why not ``jax.jacfwd`` of ``env.ee_position_at`` on the CPU); the controller
is a = clip(kp (q* - q) - kd q_dot, +-action_limit) with kp = omega^2, kd = 2 omega
(critically damped, omega = 4 rad/s: ~1 s to settle, well inside the 5 s episode). Random-reach
targets: (x, y) uniform over the box-centre range, z uniform over [0.05 m, box height] (the
volume a box could occupy there, above the table); box reach: (xi_x, xi_y, box height - 0.03 m),
3 cm into the top face, so the arm presses on the box. Sweeps follow a moving Cartesian
target: IK at every SWEEP_IK_EVERY-th step (each solve starts from the last), joint-space
interpolation between them, and a = clip(kp (q*(t) - q) + kd (q_dot*(t) - q_dot)) with
omega = SWEEP_OMEGA.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax import batching
from domcur_jax.evaluation import collectors

REACH_OMEGA = 4.0  # rad/s, natural frequency of the reaching PD law
REACH_Z_LOW = 0.05  # m, lowest random-reach target height
INTO_BOX_DEPTH = 0.03  # m, how far below the box's top face the box-reach target lies


def _require_arm(env: Any, what: str) -> None:
    if not (hasattr(env, "ee_position_at") and hasattr(env, "box_x_range")):
        raise ValueError(f"{what} needs the findbox environment (ee_position_at, box ranges); "
                         f"got {getattr(env, 'name', type(env).__name__)!r}")


def _host_kinematics(env: Any):
    import mujoco  # mujoco reads MUJOCO_GL at import: not at a tool's start

    model = env.mj_model
    return mujoco, model, mujoco.MjData(model), model.site("ee").id


def ee_positions_host(env: Any, q) -> np.ndarray:
    """Tool-centre-point positions (..., 3) for joint positions ``q (..., 7)`` by MuJoCo's CPU
    forward kinematics of the env's own model (the same numbers as ``env.ee_position_at``)."""
    mujoco, model, data, site = _host_kinematics(env)
    q = np.asarray(q, np.float64)
    out = np.empty(q.shape[:-1] + (3,))
    for index in np.ndindex(q.shape[:-1]):
        data.qpos[:] = q[index]
        mujoco.mj_kinematics(model, data)
        out[index] = data.site_xpos[site]
    return out


def solve_ik(env: Any, targets, q0=None, iterations: int = 40, damping: float = 0.05,
             max_step: float = 0.2, margin: float = 0.05) -> np.ndarray:
    """Joint positions (N, 7) whose tool centre point is near each of ``targets (N, 3)``.

    Damped least squares, position only, from ``q0`` (default the env's start pose):
    dq = J^T (J J^T + damping^2 I)^-1 (target - x), each step clipped to ``max_step`` rad, q kept
    ``margin`` inside the joint range. x and the site Jacobian J come from MuJoCo's CPU
    kinematics of ``env.mj_model`` (the model MJX runs), on the host: a differentiated
    ``env.ee_position_at`` (jax.jacfwd) gives the same J but, inside a loop, hits the XLA:CPU
    fusion slowdown described in ``envs/panda_findbox.py`` (~1 s per step instead of ~1 ms).
    """
    mujoco, model, data, site = _host_kinematics(env)
    targets = np.atleast_2d(np.asarray(targets, np.float64))
    lo = np.asarray(env.joint_range[:, 0], np.float64) + margin
    hi = np.asarray(env.joint_range[:, 1], np.float64) - margin
    start = np.clip(np.asarray(env.q_init if q0 is None else q0, np.float64), lo, hi)
    jacp = np.zeros((3, model.nv))
    out = np.empty((targets.shape[0], 7))
    for i, target in enumerate(targets):
        q = start.copy()
        for _ in range(iterations):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            mujoco.mj_jacSite(model, data, jacp, None, site)
            j = jacp[:, :7]
            dq = j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(3), target - data.site_xpos[site])
            q = np.clip(q + np.clip(dq, -max_step, max_step), lo, hi)
        out[i] = q
    return out.astype(np.float32)


def reach_targets(env: Any, key: jax.Array, num: int) -> jax.Array:
    """(num, 3) random-reach targets: (x, y) uniform over the box-centre range, z uniform in
    [REACH_Z_LOW, box height]."""
    _require_arm(env, "reach_targets")
    low = jnp.array([env.box_x_range[0], env.box_y_range[0], REACH_Z_LOW])
    high = jnp.array([env.box_x_range[1], env.box_y_range[1], 2 * env.box_half_size])
    return jax.random.uniform(key, (num, 3), minval=low, maxval=high)


def box_reach_targets(env: Any, xi: jax.Array) -> jax.Array:
    """(N, 3) targets INTO_BOX_DEPTH below the centre of each box's top face."""
    _require_arm(env, "box_reach_targets")
    z = jnp.full(xi.shape[:-1] + (1,), 2 * env.box_half_size - INTO_BOX_DEPTH)
    return jnp.concatenate([jnp.asarray(xi, jnp.float32), z], axis=-1)


SWEEP_X = (0.45, 0.7)  # m: each sweep's ends lie at x uniform in this range ...
SWEEP_Y = 0.5  # ... and at y = -+SWEEP_Y, just beyond the box range's sides
SWEEP_Z = (0.05, 0.15)  # m: sweep height, uniform, below the box's top face (0.2 m)
SWEEP_SPEED = (0.2, 0.5)  # m/s along the sweep, uniform
SWEEP_APPROACH_SPEED = 0.35  # m/s from the start pose to the sweep's first end
SWEEP_OMEGA = 8.0  # rad/s, the path-tracking PD law
SWEEP_IK_EVERY = 5  # steps between IK solves of the path


def sweep_paths(env: Any, key: jax.Array, num: int) -> np.ndarray:
    """(num, T+1, 3) Cartesian targets per step: from the start pose's tool centre point
    straight to one end of a sweep line, then along it to the other end (and held there).
    Each sweep has its own height, side, end points and speed (the module constants)."""
    _require_arm(env, "sweep_paths")
    k_x, k_z, k_side, k_speed = (np.asarray(jax.random.key_data(k)) for k in jax.random.split(key, 4))
    rng = np.random.default_rng([int(v) for v in np.concatenate([k_x, k_z, k_side, k_speed]).ravel()])
    x_ends = rng.uniform(*SWEEP_X, (num, 2))
    z = rng.uniform(*SWEEP_Z, num)
    side = rng.choice([-1.0, 1.0], num)
    speed = rng.uniform(*SWEEP_SPEED, num)
    start = ee_positions_host(env, np.asarray(env.q_init))
    time = np.arange(env.episode_length + 1) * env.dt
    paths = np.empty((num, env.episode_length + 1, 3))
    for i in range(num):
        first = np.array([x_ends[i, 0], -side[i] * SWEEP_Y, z[i]])
        last = np.array([x_ends[i, 1], side[i] * SWEEP_Y, z[i]])
        knots = np.stack([start, first, last])
        arrival = np.cumsum([0.0, np.linalg.norm(first - start) / SWEEP_APPROACH_SPEED,
                             np.linalg.norm(last - first) / speed[i]])
        paths[i] = np.stack([np.interp(time, arrival, knots[:, d]) for d in range(3)], axis=-1)
    return paths.astype(np.float32)


def joint_paths(env: Any, paths: np.ndarray) -> np.ndarray:
    """(N, T+1, 7) joint targets tracing Cartesian ``paths (N, T+1, 3)`` (IK every
    SWEEP_IK_EVERY steps, each from the previous solution; linear in between)."""
    steps = paths.shape[1]
    knots = np.unique(np.append(np.arange(0, steps, SWEEP_IK_EVERY), steps - 1))
    out = np.empty(paths.shape[:2] + (7,), np.float32)
    for i, path in enumerate(paths):
        q, solved = np.asarray(env.q_init, np.float64), []
        for k in knots:
            q = solve_ik(env, path[k][None], q0=q, iterations=15)[0]
            solved.append(q)
        solved = np.asarray(solved)
        out[i] = np.stack([np.interp(np.arange(steps), knots, solved[:, j]) for j in range(7)], axis=-1)
    return out


@functools.lru_cache(maxsize=8)
def _path_runner(env: Any, batch_size: int, env_batching: str, omega: float):
    kp, kd = omega**2, 2.0 * omega

    def act(q_path, obs, t, k):
        q, qd = obs[:7], obs[7:14]
        q_target = q_path[t]
        qd_target = (q_path[t + 1] - q_target) / env.dt
        return kp * (q_target - q) + kd * (qd_target - qd)

    return collectors.make_controller_collect(env, act, batch_size, env_batching)


def collect_sweep(env: Any, num_episodes: int, key: jax.Array, xi: jax.Array | None = None,
                  batch_size: int | None = None, env_batching: str = "auto", return_info: bool = False):
    """Sweeps (``sweep_paths``) with boxes at ``xi (N, 2)`` (default: drawn from p(xi)); the
    actions never depend on xi."""
    _require_arm(env, "the sweep collector")
    k_xi, k_path, k_run = jax.random.split(key, 3)
    if xi is None:
        xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_episodes))
    xi = jnp.asarray(xi, jnp.float32)
    batch_size = collectors.default_batch_size(env, num_episodes, batch_size, batching.resolve(env_batching, env))
    run = _path_runner(env, batch_size, env_batching, SWEEP_OMEGA)
    q_paths = joint_paths(env, sweep_paths(env, k_path, num_episodes))
    return collectors.collect_controlled(run, q_paths, xi, batch_size, k_run, return_info)


@functools.lru_cache(maxsize=8)
def _reach_runner(env: Any, batch_size: int, env_batching: str, omega: float):
    kp, kd = omega**2, 2.0 * omega

    def act(q_target, obs, t, k):
        q, qd = obs[:7], obs[7:14]
        return kp * (q_target - q) - kd * qd

    return collectors.make_controller_collect(env, act, batch_size, env_batching)


def collect_reach(env: Any, targets: jax.Array, xi: jax.Array, key: jax.Array, batch_size: int | None = None,
                  env_batching: str = "auto", omega: float = REACH_OMEGA, return_info: bool = False):
    """Episodes reaching ``targets (N, 3)`` with boxes at ``xi (N, 2)`` (IK once per episode on the
    host, then the PD law of the module docstring). One compiled rollout serves every target."""
    _require_arm(env, "collect_reach")
    targets, xi = jnp.asarray(targets, jnp.float32), jnp.asarray(xi, jnp.float32)
    mode = batching.resolve(env_batching, env)
    batch_size = collectors.default_batch_size(env, int(targets.shape[0]), batch_size, mode)
    run = _reach_runner(env, batch_size, env_batching, float(omega))
    return collectors.collect_controlled(run, solve_ik(env, targets), xi, batch_size, key, return_info)


def collect_random_reach(env: Any, num_episodes: int, key: jax.Array, batch_size: int | None = None,
                         env_batching: str = "auto", return_info: bool = False):
    """Random reach (findbox): each episode reaches one ``reach_targets`` point; xi ~ p(xi)."""
    _require_arm(env, "the random-reach collector")
    k_xi, k_target, k_run = jax.random.split(key, 3)
    xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_episodes))
    return collect_reach(env, reach_targets(env, k_target, num_episodes), xi, k_run, batch_size,
                         env_batching, return_info=return_info)


def collect_box_reach(env: Any, num_episodes: int, key: jax.Array, batch_size: int | None = None,
                      env_batching: str = "auto", return_info: bool = False):
    """The findbox reference policy: knows xi and reaches into the top of the box."""
    _require_arm(env, "the box-reach collector")
    k_xi, k_run = jax.random.split(key)
    xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_episodes))
    return collect_reach(env, box_reach_targets(env, xi), xi, k_run, batch_size, env_batching,
                         return_info=return_info)
