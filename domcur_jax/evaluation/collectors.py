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

The findbox arm's collectors (random reach, box reach, sweeps) are in ``arm_collectors``.
"""
from __future__ import annotations

import functools
import math
import types
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax import batching
from domcur_jax.collect import make_collect
from domcur_jax.evaluation.dataset import IndependentTransitions, TransitionDataset, transition_arrays

SPOTS_SIGMAS: tuple[float, ...] = (1.0, 5.0, 10.0, 20.0)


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


def default_batch_size(env: Any, num_episodes: int, batch_size: int | None, mode: str) -> int:
    """Episodes per compiled chunk: ``batch_size`` if given, else up to 1024 (vmap) or 64."""
    if batch_size is not None:
        return batch_size
    return min(num_episodes, 1024 if mode == "vmap" else 64)


def collect_controlled(run: Callable, controls: jax.Array, xi: jax.Array, batch_size: int, key: jax.Array,
                       return_info: bool = False):
    """Episodes of ``run`` (from ``make_controller_collect``), episode i with its own controller
    input ``controls[i]`` and domain ``xi[i]``; the last chunk is padded with copies, then cut."""
    n = int(xi.shape[0])
    pad = math.ceil(n / batch_size) * batch_size - n
    padded = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x  # noqa: E731
    controls, xi = padded(jnp.asarray(controls)), padded(jnp.asarray(xi, jnp.float32))

    def run_chunk(k, i):
        chunk = slice(i * batch_size, (i + 1) * batch_size)
        obs, actions, info = run(k, xi[chunk], controls[chunk])
        return obs, actions, xi[chunk], info

    obs, actions, xi_out, info = _chunked(run_chunk, n, batch_size, key)
    return _to_dataset(obs, actions, xi_out, info, return_info)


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

    batch_size = default_batch_size(env, num_episodes, batch_size, batching.resolve(config.env_batching, env))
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
    batch_size = default_batch_size(env, num_episodes, batch_size, mode)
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


__all__ = [
    "SPOTS_SIGMAS", "IndependentTransitions", "transition_arrays", "truncate", "rollout_view",
    "default_batch_size", "make_controller_collect", "collect_controlled", "collect_policy", "collect_random",
    "uniform_transition", "collect_uniform", "spots_tour",
]
