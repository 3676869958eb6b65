"""Data collectors for the evaluations (paper §IV; docs/architecture.md, "Evaluation"): each one records a fixed
number of episodes of (s, a, s', xi) with a given key.

Collectors
----------
``collect_policy``      a trained PPO policy (domain curiosity, curiosity, or the ``task``
                        baseline) from a ``TrainState``, run exactly as it was trained
                        (``domcur_jax.train.make_collect``: stochastic actions).
``collect_random``      Gaussian actions a ~ N(0, sigma^2 I) in env units (spots: sigma in
                        ``SPOTS_SIGMAS`` = 1, 5, 10, 20).
``collect_uniform``     spots only: *independent* transitions -- each starts from a uniformly
                        random arena position with the alpha the env emits there, takes a random
                        action and steps the env once (no time consistency; paper §IV-A).
``collect_random_reach`` findbox: reach a random point of the box's range (joint-space PD toward
                        an inverse-kinematics solution; ``reach_targets`` says which points).
``collect_box_reach``   findbox reference policy: knows xi and reaches into the box's top face.
``collect_sweep``       findbox, xi-blind: the hand sweeps across the box range at box height
                        (``sweep_paths`` says how), so that most episodes run into the box once.

Layout and conventions
----------------------
- Episodic collectors return a ``TransitionDataset`` (batch-major; obs (N, T+1, obs_size),
  actions (N, T, action_size), xi (N, xi_size)); ``a_t`` takes ``s_t`` to ``s_{t+1}``.
- Actions are stored *as applied*: clipped to [-env.action_limit, env.action_limit] per
  component, the clip every environment applies first (findbox's further joint-limit shaping
  happens inside the env and is not stored).
- xi is drawn per episode with ``env.sample_domain``, independently for every episode.
- ``collect_uniform`` returns ``IndependentTransitions`` (obs, next_obs (N, T, obs_size)):
  independent transitions cannot be written in the chained layout of ``TransitionDataset``
  (it stores s_{t+1} once, as the end of transition t *and* the start of t + 1). It has the
  same episode axis, weights, ``take`` and ``num_episodes`` (so ``dataset.split`` works on it)
  and converts to what the evaluators need (``observations`` for the Bayes posterior).
- ``return_info=True`` also returns the env's per-step info scalars, batch-major (N, T)
  (e.g. findbox ``box_contact_force`` for the end-effector figure).
- Batching of the environment follows ``domcur_jax.batching`` (``env_batching="auto"``:
  vmap on accelerators, the env's preference on the CPU); episodes are collected in chunks of
  ``batch_size`` (one compiled function per chunk size; the last chunk is a full one, cut).

The Uniform sampler builds its start state through the env's own rules: ``env.reset`` (for the
state's structure and a fresh physics key), then the position replaced by a uniform draw and
alpha drawn from ``env.alpha_mean_and_var`` at that position -- the law ``env.step`` itself
uses -- and the transition is one ``env.step``. Its action is uniform over the action box
(``action_std=None``) or Gaussian with that std (clipped as above).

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
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax import batching
from domcur_jax.evaluation.dataset import IndependentTransitions, TransitionDataset, transition_arrays

SPOTS_SIGMAS: tuple[float, ...] = (1.0, 5.0, 10.0, 20.0)
REACH_OMEGA = 4.0  # rad/s, natural frequency of the reaching PD law
REACH_Z_LOW = 0.05  # m, lowest random-reach target height
INTO_BOX_DEPTH = 0.03  # m, how far below the box's top face the box-reach target lies


# --- layouts (IndependentTransitions and transition_arrays live in dataset) ----------------


def truncate(data, num_steps: int):
    """The first ``num_steps`` transitions of every episode (same layout)."""
    if not 1 <= num_steps <= data.episode_length:
        raise ValueError(f"truncate: need 1 <= num_steps <= T = {data.episode_length}, got {num_steps}")
    if isinstance(data, IndependentTransitions):
        return data.replace(obs=data.obs[:, :num_steps], actions=data.actions[:, :num_steps],
                            next_obs=data.next_obs[:, :num_steps])
    return data.replace(obs=data.obs[:, : num_steps + 1], actions=data.actions[:, :num_steps])


def rollout_view(data: TransitionDataset, info: dict | None = None) -> Any:
    """A time-major, Rollout-like view (``.obs`` (T+1, B, o), ``.xi``, ``.info`` (T, B)) for
    the figures in ``experiments.plots`` that take a Rollout."""
    import types

    obs = np.swapaxes(np.asarray(data.obs), 0, 1)
    info_tm = {k: np.swapaxes(np.asarray(v), 0, 1) for k, v in (info or {}).items()}
    return types.SimpleNamespace(obs=obs, xi=np.asarray(data.xi), info=info_tm)


# --- generic chunked episode collection ----------------------------------------------------


def _chunked(run_chunk: Callable[[jax.Array, int], tuple], num_episodes: int, batch_size: int,
             key: jax.Array) -> tuple:
    """Call ``run_chunk(key_i, i)`` (-> batch-major pytree with B = batch_size) until
    ``num_episodes`` are collected; concatenate on the host and cut."""
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    parts = [jax.device_get(run_chunk(jax.random.fold_in(key, i), i))
             for i in range(math.ceil(num_episodes / batch_size))]
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0)[:num_episodes], *parts)


def _to_dataset(obs, actions, xi, info, return_info: bool):
    ds = TransitionDataset(obs=np.asarray(obs, np.float32), actions=np.asarray(actions, np.float32),
                           xi=np.asarray(xi, np.float32))
    return (ds, {k: np.asarray(v) for k, v in info.items()}) if return_info else ds


def _default_batch(env: Any, num_episodes: int, batch_size: int | None, mode: str) -> int:
    if batch_size is not None:
        return batch_size
    return min(num_episodes, 1024 if mode == "vmap" else 64)


def make_controller_collect(
    env: Any,
    act: Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array],
    batch_size: int,
    env_batching: str = "auto",
    env_batching_chunk: int = 8,
) -> Callable[[jax.Array, jax.Array, Any], tuple]:
    """Jitted ``run(key, xi (B, x), params) -> (obs (B,T+1,o), actions (B,T,a), info (B,T))``.

    ``act(params_i, obs_i, t, key_i) -> action_i`` is one episode's controller (vmapped over
    the batch; ``params`` is a batch-major pytree, e.g. joint targets). Stored actions are
    clipped to the env's action limit.
    """
    mode = batching.resolve(env_batching, env)
    env_reset = batching.batched(env.reset, mode, env_batching_chunk)
    env_step = batching.batched(env.step, mode, env_batching_chunk)
    batched_act = jax.vmap(act, in_axes=(0, 0, None, 0))

    @jax.jit
    def run(key, xi, params):
        k_reset, k_act = jax.random.split(key)
        state = env_reset(jax.random.split(k_reset, batch_size), xi)

        def body(state, inputs):
            t, step_key = inputs
            action = jnp.clip(batched_act(params, state.obs, t, jax.random.split(step_key, batch_size)),
                              -env.action_limit, env.action_limit)
            next_state = env_step(state, action)
            return next_state, (state.obs, action, next_state.info)

        steps = (jnp.arange(env.episode_length), jax.random.split(k_act, env.episode_length))
        final, (obs, actions, info) = jax.lax.scan(body, state, steps)
        obs = jnp.concatenate([obs, final.obs[None]])
        bm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        return bm(obs), bm(actions), jax.tree.map(bm, info)

    return run


# --- trained policies ----------------------------------------------------------------------


def collect_policy(env: Any, config: Any, ts: Any, num_episodes: int, key: jax.Array,
                   batch_size: int | None = None, return_info: bool = False):
    """Episodes of the trained policy in ``ts`` (``config``: its TrainConfig), run as in training
    (stochastic actions; ``method="random"`` gives that config's Gaussian collector)."""
    from domcur_jax.collect import make_collect

    batch_size = _default_batch(env, num_episodes, batch_size, batching.resolve(config.env_batching, env))
    collect = jax.jit(make_collect(env, config, batch_size))

    def run_chunk(k, _):
        r = collect(ts, k)  # r.actions are the applied (clipped) actions
        bm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        return bm(r.obs), bm(r.actions), r.xi, jax.tree.map(bm, r.info)

    obs, actions, xi, info = _chunked(run_chunk, num_episodes, batch_size, key)
    return _to_dataset(obs, actions, xi, info, return_info)


# --- random Gaussian actions ---------------------------------------------------------------


def collect_random(env: Any, sigma: float, num_episodes: int, key: jax.Array, batch_size: int | None = None,
                   env_batching: str = "auto", return_info: bool = False):
    """Episodes of i.i.d. Gaussian actions a_t ~ N(0, sigma^2 I) (env units), clipped as applied."""
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    mode = batching.resolve(env_batching, env)
    batch_size = _default_batch(env, num_episodes, batch_size, mode)
    sigma = float(sigma)

    def act(_, obs, t, k):
        return sigma * jax.random.normal(k, (env.action_size,))

    run = make_controller_collect(env, act, batch_size, env_batching)
    sample_domain = jax.vmap(env.sample_domain)

    def run_chunk(k, _):
        k_xi, k_run = jax.random.split(k)
        xi = sample_domain(jax.random.split(k_xi, batch_size))
        obs, actions, info = run(k_run, xi, jnp.zeros(batch_size))
        return obs, actions, xi, info

    obs, actions, xi, info = _chunked(run_chunk, num_episodes, batch_size, key)
    return _to_dataset(obs, actions, xi, info, return_info)


# --- Uniform (spots) -----------------------------------------------------------------------


def _require_spots(env: Any, what: str) -> None:
    if not (hasattr(env, "alpha_mean_and_var") and hasattr(env, "arena_half_width")):
        raise ValueError(f"{what} needs the spots environment (alpha_mean_and_var, arena_half_width); "
                         f"got {getattr(env, 'name', type(env).__name__)!r}")


def uniform_transition(env: Any, key: jax.Array, xi: jax.Array, action_std: float | None = None):
    """One Uniform transition (s, a, s') of spots for domain ``xi``; pure, jit/vmap-able.

    s: position uniform over the arena, alpha drawn by the env's observation law there; a:
    uniform over the action box (``action_std=None``) or N(0, action_std^2), clipped; s' =
    ``env.step`` of that state.
    """
    k_reset, k_pos, k_alpha, k_act = jax.random.split(key, 4)
    state = env.reset(k_reset, xi)
    half = env.arena_half_width
    position = jax.random.uniform(k_pos, (2,), minval=-half, maxval=half)
    mean, var = env.alpha_mean_and_var(position, xi)
    alpha = mean + jnp.sqrt(var) * jax.random.normal(k_alpha)
    state = state.replace(obs=jnp.concatenate([position, alpha[None]]).astype(state.obs.dtype))
    if action_std is None:
        action = jax.random.uniform(k_act, (env.action_size,), minval=-env.action_limit, maxval=env.action_limit)
    else:
        action = jnp.clip(action_std * jax.random.normal(k_act, (env.action_size,)),
                          -env.action_limit, env.action_limit)
    return state.obs, action, env.step(state, action).obs


@functools.partial(jax.jit, static_argnums=(0, 2, 3, 4))
def _uniform_batch(env, key, num_episodes, num_steps, action_std):
    k_xi, k_tr = jax.random.split(key)
    xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_episodes))
    keys = jax.random.split(k_tr, num_episodes * num_steps)
    keys = keys.reshape((num_episodes, num_steps) + keys.shape[1:])
    one = lambda k, x: uniform_transition(env, k, x, action_std)  # noqa: E731
    s, a, s2 = jax.vmap(jax.vmap(one, in_axes=(0, None)))(keys, xi)
    return s, a, s2, xi


def collect_uniform(env: Any, num_episodes: int, key: jax.Array, num_steps: int | None = None,
                    action_std: float | None = None) -> IndependentTransitions:
    """``num_episodes`` episodes (one xi each) of ``num_steps`` (default env.episode_length)
    independent Uniform transitions (see ``uniform_transition``)."""
    _require_spots(env, "the Uniform collector")
    num_steps = env.episode_length if num_steps is None else int(num_steps)
    if num_episodes < 1 or num_steps < 1:
        raise ValueError(f"need num_episodes >= 1 and num_steps >= 1, got {num_episodes}, {num_steps}")
    s, a, s2, xi = jax.device_get(_uniform_batch(env, key, int(num_episodes), num_steps,
                                                 None if action_std is None else float(action_std)))
    return IndependentTransitions(obs=np.asarray(s, np.float32), actions=np.asarray(a, np.float32),
                                  next_obs=np.asarray(s2, np.float32), xi=np.asarray(xi, np.float32))


def spots_tour(env: Any, key: jax.Array, xi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One scripted spots episode that visits the honeypot and all three spots in a random
    order: ``(obs (T+1, 3), actions (T, 2))``; pure, jit/vmap-able.

    A probe of what a model has learned (every spot is entered from outside once, then
    the honeypot), not one of the paper's collectors. Each goal counts as visited within
    0.7 of its centre; the action is a proportional step towards the goal plus N(0, 5^2)
    noise, clipped by the env.
    """
    _require_spots(env, "the spots tour")
    targets = jnp.concatenate([env.spot_centres, env.honeypot_centre[None]])
    order = jax.random.permutation(key, 4)
    state = env.reset(key, xi)

    def step(carry, k):
        state, visited = carry
        goal = targets[order[jnp.minimum(visited, 3)]]
        action = 8.0 * (goal - state.obs[:2]) + 5.0 * jax.random.normal(k, (2,))
        new = env.step(state, action)
        visited = visited + (jnp.linalg.norm(new.obs[:2] - goal) < 0.7)
        return (new, visited), (state.obs, action)

    (final, _), (obs, actions) = jax.lax.scan(step, (state, 0), jax.random.split(key, env.episode_length))
    return jnp.concatenate([obs, final.obs[None]]), actions


# --- reaching (findbox) --------------------------------------------------------------------


def _require_arm(env: Any, what: str) -> None:
    if not (hasattr(env, "ee_position_at") and hasattr(env, "box_x_range")):
        raise ValueError(f"{what} needs the findbox environment (ee_position_at, box ranges); "
                         f"got {getattr(env, 'name', type(env).__name__)!r}")


def _host_kinematics(env: Any):
    import mujoco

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

    return make_controller_collect(env, act, batch_size, env_batching)


def collect_sweep(env: Any, num_episodes: int, key: jax.Array, xi: jax.Array | None = None,
                  batch_size: int | None = None, env_batching: str = "auto", return_info: bool = False):
    """Sweeps (``sweep_paths``) with boxes at ``xi (N, 2)`` (default: drawn from p(xi)); the
    actions never depend on xi."""
    _require_arm(env, "the sweep collector")
    k_xi, k_path, k_run = jax.random.split(key, 3)
    if xi is None:
        xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_episodes))
    xi = jnp.asarray(xi, jnp.float32)
    mode = batching.resolve(env_batching, env)
    batch_size = _default_batch(env, num_episodes, batch_size, mode)
    run = _path_runner(env, batch_size, env_batching, SWEEP_OMEGA)
    q_paths = jnp.asarray(joint_paths(env, sweep_paths(env, k_path, num_episodes)))
    pad = math.ceil(num_episodes / batch_size) * batch_size - num_episodes
    padded = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x  # noqa: E731
    q_paths, xi_p = padded(q_paths), padded(xi)

    def run_chunk(k, i):
        sl = slice(i * batch_size, (i + 1) * batch_size)
        obs, actions, info = run(k, xi_p[sl], q_paths[sl])
        return obs, actions, xi_p[sl], info

    obs, actions, xi_out, info = _chunked(run_chunk, num_episodes, batch_size, k_run)
    return _to_dataset(obs, actions, xi_out, info, return_info)


@functools.lru_cache(maxsize=8)
def _reach_runner(env: Any, batch_size: int, env_batching: str, omega: float):
    kp, kd = omega**2, 2.0 * omega

    def act(q_target, obs, t, k):
        q, qd = obs[:7], obs[7:14]
        return kp * (q_target - q) - kd * qd

    return make_controller_collect(env, act, batch_size, env_batching)


def collect_reach(env: Any, targets: jax.Array, xi: jax.Array, key: jax.Array, batch_size: int | None = None,
                  env_batching: str = "auto", omega: float = REACH_OMEGA, return_info: bool = False):
    """Episodes reaching ``targets (N, 3)`` with boxes at ``xi (N, 2)`` (IK once per episode on the
    host, then the PD law of the module docstring). One compiled rollout serves every target."""
    _require_arm(env, "collect_reach")
    targets, xi = jnp.asarray(targets, jnp.float32), jnp.asarray(xi, jnp.float32)
    n = int(targets.shape[0])
    mode = batching.resolve(env_batching, env)
    batch_size = _default_batch(env, n, batch_size, mode)
    run = _reach_runner(env, batch_size, env_batching, float(omega))
    pad = math.ceil(n / batch_size) * batch_size - n
    padded = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x  # noqa: E731
    q_targets, xi_p = padded(jnp.asarray(solve_ik(env, targets))), padded(xi)

    def run_chunk(k, i):
        sl = slice(i * batch_size, (i + 1) * batch_size)
        obs, actions, info = run(k, xi_p[sl], q_targets[sl])
        return obs, actions, xi_p[sl], info

    obs, actions, xi_out, info = _chunked(run_chunk, n, batch_size, key)
    return _to_dataset(obs, actions, xi_out, info, return_info)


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


__all__ = [
    "SPOTS_SIGMAS", "IndependentTransitions", "transition_arrays", "truncate", "rollout_view",
    "make_controller_collect", "collect_policy", "collect_random", "uniform_transition",
    "collect_uniform", "ee_positions_host", "solve_ik", "reach_targets", "box_reach_targets", "collect_reach",
    "collect_random_reach", "collect_box_reach", "sweep_paths", "joint_paths", "collect_sweep",
]
