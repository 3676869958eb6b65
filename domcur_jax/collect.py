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
    num_envs = config.num_envs if num_envs is None else num_envs
    method = rewards.method(config.method)
    model = make_model(env, config)
    mode = batching.resolve(config.env_batching, env)
    env_reset = batching.batched(env.reset, mode, config.env_batching_chunk)
    env_step = batching.batched(env.step, mode, config.env_batching_chunk)
    sample_domain = jax.vmap(env.sample_domain)
    record_batch = None if record is None else jax.vmap(record)
    batched_observe = jax.vmap(model.observe, in_axes=(None, 0, 0, 0, 0))

    def policy_inputs(ts: Any, obs: jax.Array, belief: bkf.Belief) -> jax.Array:
        x = jnp.clip(ts.obs_stats.normalize(obs), -10.0, 10.0)
        if config.policy_input == "state_belief":
            x = jnp.concatenate([x, belief.mean, jnp.log(belief.var)], axis=-1)
        return x

    def random_actions(step_key: jax.Array) -> jax.Array:
        scale = config.random_action_std / env.action_limit
        return scale * jax.random.normal(step_key, (num_envs, env.action_size))

    def collect(
        ts: Any, key: jax.Array, xi: jax.Array | None = None, random_envs: jax.Array | None = None
    ) -> Rollout:
        k_xi, k_reset, k_act = jax.random.split(key, 3)
        if xi is None:
            xi = sample_domain(jax.random.split(k_xi, num_envs))  # line 4
        state = layout.split(env_reset(jax.random.split(k_reset, num_envs), xi))  # line 5
        prior = model.prior(ts.model)  # line 6
        belief = layout.split(jax.tree.map(lambda p: jnp.broadcast_to(p, (num_envs,) + p.shape), prior))

        def policy_actions(x: jax.Array, step_key: jax.Array, step_noise: jax.Array | None):
            if step_noise is None:  # white noise drawn per step (plain PPO)
                return ppo.sample_action(ts.policy, config.ppo, x, step_key)
            return ppo.action_from_noise(ts.policy, config.ppo, x, step_noise)

        def env_step_fn(carry, xs):
            state, belief = carry
            step_key, step_noise = xs
            x = policy_inputs(ts, state.obs, belief)
            if not method.learns_policy:
                u = random_actions(step_key)
                log_prob = jnp.zeros(num_envs)
            elif random_envs is None:
                u, log_prob = policy_actions(x, step_key, step_noise)  # line 8
            else:
                k_policy, k_random = jax.random.split(step_key)
                u, log_prob = policy_actions(x, k_policy, step_noise)
                u = jnp.where(random_envs[:, None], random_actions(k_random), u)
            # The model and the buffer see the applied (clipped) action, or the policy is
            # paid for steps the model was told wrongly about; PPO keeps the raw u.
            action = env.action_limit * jnp.clip(u, -1.0, 1.0)
            next_state = env_step(state, action)  # line 10
            s, s_next = state.obs, next_state.obs
            # lines 9, 11, 12: pre-update error, belief update, post-update error
            eps_pre, eps_post, next_belief = batched_observe(ts.model, belief, s, action, s_next)
            out = dict(
                obs=s, policy_inputs=x, actions=action, unit_actions=u, log_probs=log_prob,
                eps_pre=eps_pre, eps_post=eps_post,
                task_reward=next_state.reward, info=next_state.info, done=next_state.done,
            )
            if record_batch is not None:
                out["recorded"] = record_batch(next_state)
            return (next_state, next_belief), out

        step_keys = jax.random.split(k_act, env.episode_length)
        noise = None  # white: each step draws its own
        if config.ppo.noise_exponent > 0 and method.learns_policy:
            # One coloured sequence per episode and action dimension, drawn up front, from
            # the end of the model warm-up on; the warm-up keeps white noise, whose random
            # walks teach the model more (docs/tuning.md#ppo).
            coloured = coloured_normal(
                jax.random.fold_in(k_act, 1), config.ppo.noise_exponent, env.episode_length,
                (num_envs, env.action_size),
            )
            white = jax.random.normal(jax.random.fold_in(k_act, 2), coloured.shape)
            noise = jnp.where(ts.iteration >= config.model_warmup, coloured, white)
        (final, _), out = jax.lax.scan(env_step_fn, (state, belief), (step_keys, noise))
        obs = jnp.concatenate([out.pop("obs"), final.obs[None]])
        if record_batch is not None:  # the reset state first, then the stepped ones
            out["recorded"] = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest]),
                                           record_batch(state), out["recorded"])
        return Rollout(obs=layout.split(obs, axis=1), xi=layout.split(xi), **layout.split(out, axis=1))

    return collect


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
