"""Algorithm 1, lines 4-15: collect a batch of episodes with the policy, the model's
pre/post-update errors and belief updates (``make_collect``), and mask the episodes whose
physics went non-finite (``mask_nonfinite``)."""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from domcur_jax import batching, bkf, ppo, rewards
from domcur_jax.config import TrainConfig, make_model
from domcur_jax.noise import coloured_normal
from domcur_jax.sharding import Layout


@struct.dataclass
class Rollout:
    """One batch of episodes, time-major (T, B, ...) except where noted."""

    obs: jax.Array  # (T+1, B, obs_size)
    policy_inputs: jax.Array  # (T, B, input_size)
    actions: jax.Array  # (T, B, action_size) applied env actions a = limit * clip(u, -1, 1)
    unit_actions: jax.Array  # (T, B, action_size) sampled u, a = action_limit * u
    log_probs: jax.Array  # (T, B)
    eps_pre: jax.Array  # (T, B)
    eps_post: jax.Array  # (T, B)
    task_reward: jax.Array  # (T, B) the env's own reward (state.reward)
    info: dict  # the env's per-step info scalars, each (T, B): control_cost, contact_cost, ...
    done: jax.Array  # (T, B)
    xi: jax.Array  # (B, xi_size)
    # (T+1, B, ...) ``record(state)`` of the reset and every stepped state, when asked for
    # (``make_collect(..., record=)``; e.g. the MJX qpos to render an episode), else None.
    recorded: Any = None

    @property
    def control_cost(self) -> jax.Array:
        return self.info["control_cost"]

    @property
    def contact_cost(self) -> jax.Array:
        return self.info["contact_cost"]


@dataclasses.dataclass(frozen=True)
class Collector:
    """What ``collect`` needs besides the train state: the env, the model and their batched functions."""

    env: Any
    config: TrainConfig
    num_envs: int
    method: rewards.Method
    model: bkf.BKF
    env_reset: Callable
    env_step: Callable
    record: Callable | None  # record(env_state) of one env, vmapped; None: nothing recorded
    layout: Layout


def make_collect(
    env: Any, config: TrainConfig, num_envs: int | None = None,
    record: Callable[[Any], Any] | None = None, layout: Layout = Layout(),
) -> Callable[..., Rollout]:
    """``collect(ts, key[, xi, random_envs]) -> Rollout``: Algorithm 1, lines 4-15.

    Used by ``train_step`` and, with another ``env`` (e.g. longer episodes) or
    ``num_envs``, to evaluate a trained policy the same way it was trained.
    ``random_envs`` ((num_envs,) bool, default none) marks episodes that take the random
    collector's actions instead of the policy's (``TrainConfig.model_random_fraction``).
    ``record(env_state) -> pytree`` (one env's state, unbatched) adds ``Rollout.recorded``:
    what it returns for the reset state and after every step, without changing the rest.
    ``layout`` splits the episodes over its devices (``domcur_jax.sharding``).
    """
    mode = batching.resolve(config.env_batching, env)
    collector = Collector(
        env=env, config=config, num_envs=config.num_envs if num_envs is None else num_envs,
        method=rewards.method(config.method), model=make_model(env, config),
        env_reset=batching.batched(env.reset, mode, config.env_batching_chunk),
        env_step=batching.batched(env.step, mode, config.env_batching_chunk),
        record=None if record is None else jax.vmap(record), layout=layout,
    )
    return functools.partial(collect, collector)


def collect(
    c: Collector, ts: Any, key: jax.Array, xi: jax.Array | None = None, random_envs: jax.Array | None = None
) -> Rollout:
    """``num_envs`` episodes of ``env.episode_length`` steps (see ``make_collect``)."""
    k_xi, k_reset, k_act = jax.random.split(key, 3)
    if xi is None:
        xi = jax.vmap(c.env.sample_domain)(jax.random.split(k_xi, c.num_envs))  # line 4
    state = c.layout.split(c.env_reset(jax.random.split(k_reset, c.num_envs), xi))  # line 5
    prior = c.model.prior(ts.model)  # line 6
    belief = c.layout.split(jax.tree.map(lambda p: jnp.broadcast_to(p, (c.num_envs,) + p.shape), prior))
    step_keys = jax.random.split(k_act, c.env.episode_length)
    step = functools.partial(collect_step, c, ts, random_envs)
    (final, _), out = jax.lax.scan(step, (state, belief), (step_keys, exploration_noise(c, ts, k_act)))
    obs = jnp.concatenate([out.pop("obs"), final.obs[None]])
    if c.record is not None:  # the reset state first, then the stepped ones
        out["recorded"] = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest]),
                                       c.record(state), out["recorded"])
    return Rollout(obs=c.layout.split(obs, axis=1), xi=c.layout.split(xi), **c.layout.split(out, axis=1))


def collect_step(c: Collector, ts: Any, random_envs: jax.Array | None, carry: tuple, xs: tuple) -> tuple[tuple, dict]:
    """One step of every episode (lines 7-12): act, step the env, score the model before and
    after the belief update that observes the transition; ``lax.scan``'s body."""
    state, belief = carry
    step_key, step_noise = xs
    x = policy_inputs(c.config, ts, state.obs, belief)
    u, log_prob = step_actions(c, ts, x, step_key, step_noise, random_envs)  # line 8
    # The model and the buffer see the applied (clipped) action, or the policy is
    # paid for steps the model was told wrongly about; PPO keeps the raw u.
    action = c.env.action_limit * jnp.clip(u, -1.0, 1.0)
    next_state = c.env_step(state, action)  # line 10
    s, s_next = state.obs, next_state.obs
    # lines 9, 11, 12: pre-update error, belief update, post-update error
    observe = jax.vmap(c.model.observe, in_axes=(None, 0, 0, 0, 0))
    eps_pre, eps_post, next_belief = observe(ts.model, belief, s, action, s_next)
    out = dict(
        obs=s, policy_inputs=x, actions=action, unit_actions=u, log_probs=log_prob,
        eps_pre=eps_pre, eps_post=eps_post,
        task_reward=next_state.reward, info=next_state.info, done=next_state.done,
    )
    if c.record is not None:
        out["recorded"] = c.record(next_state)
    return (next_state, next_belief), out


def policy_inputs(config: TrainConfig, ts: Any, obs: jax.Array, belief: bkf.Belief) -> jax.Array:
    """What the policy sees: the normalised state, clipped to +-10, and with
    ``policy_input="state_belief"`` the belief's mean and log variance."""
    x = jnp.clip(ts.obs_stats.normalize(obs), -10.0, 10.0)
    if config.policy_input == "state_belief":
        x = jnp.concatenate([x, belief.mean, jnp.log(belief.var)], axis=-1)
    return x


def step_actions(c: Collector, ts: Any, x: jax.Array, step_key: jax.Array, step_noise: jax.Array | None,
                 random_envs: jax.Array | None) -> tuple[jax.Array, jax.Array]:
    """(u, log pi(u|x)) of every episode: the policy's, the random collector's where
    ``random_envs`` says so (log-prob 0 for a method without a policy)."""
    if not c.method.learns_policy:
        return random_actions(c, step_key), jnp.zeros(c.num_envs)
    if random_envs is None:
        return policy_actions(c.config, ts, x, step_key, step_noise)
    k_policy, k_random = jax.random.split(step_key)
    u, log_prob = policy_actions(c.config, ts, x, k_policy, step_noise)
    return jnp.where(random_envs[:, None], random_actions(c, k_random), u), log_prob


def policy_actions(config: TrainConfig, ts: Any, x: jax.Array, step_key: jax.Array, step_noise: jax.Array | None):
    """The policy's sample: white noise drawn per step (plain PPO), or the given noise."""
    if step_noise is None:
        return ppo.sample_action(ts.policy, config.ppo, x, step_key)
    return ppo.action_from_noise(ts.policy, config.ppo, x, step_noise)


def random_actions(c: Collector, step_key: jax.Array) -> jax.Array:
    """The random collector's Gaussian u, of std ``random_action_std`` in env action units."""
    scale = c.config.random_action_std / c.env.action_limit
    return scale * jax.random.normal(step_key, (c.num_envs, c.env.action_size))


def exploration_noise(c: Collector, ts: Any, k_act: jax.Array) -> jax.Array | None:
    """The policy's noise for the whole episode, (T, B, action_size), or None for white noise
    drawn per step. With ``ppo.noise_exponent`` > 0: one coloured sequence per episode and
    action dimension from the end of the model warm-up on; the warm-up keeps white noise,
    whose random walks teach the model more (docs/tuning.md#ppo)."""
    if not (c.config.ppo.noise_exponent > 0 and c.method.learns_policy):
        return None
    shape = (c.num_envs, c.env.action_size)
    coloured = coloured_normal(jax.random.fold_in(k_act, 1), c.config.ppo.noise_exponent, c.env.episode_length, shape)
    white = jax.random.normal(jax.random.fold_in(k_act, 2), coloured.shape)
    return jnp.where(ts.iteration >= c.config.model_warmup, coloured, white)


def finite_episodes(rollout: Rollout) -> jax.Array:
    """(B,) True for the episodes whose states, errors and env info are all finite."""

    def all_finite(x: jax.Array) -> jax.Array:
        return jnp.all(jnp.isfinite(x.reshape(x.shape[0], x.shape[1], -1)), axis=(0, 2))

    r = rollout
    checked = [r.obs, r.eps_pre, r.eps_post] + [x[..., None] for x in jax.tree.leaves(r.info)]
    return functools.reduce(jnp.logical_and, [all_finite(x) for x in checked])


def mask_nonfinite(rollout: Rollout) -> tuple[Rollout, jax.Array]:
    """(rollout with every entry of a non-finite episode zeroed, the (B,) valid mask).

    Zeroing, not only weighting, keeps NaN out of every gradient (0 * NaN = NaN).
    """
    valid = finite_episodes(rollout)

    def zero_invalid(x: jax.Array) -> jax.Array:
        if x.ndim >= 2 and x.shape[1] == valid.shape[0]:
            mask = valid.reshape((1, -1) + (1,) * (x.ndim - 2))
            return jnp.where(mask, x, jnp.zeros_like(x))
        return x

    scrubbed = rollout.replace(**{
        f.name: jax.tree.map(zero_invalid, getattr(rollout, f.name))
        for f in dataclasses.fields(rollout) if f.name != "xi"
    })
    return scrubbed, valid
