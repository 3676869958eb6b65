"""Pure-JAX PPO: Gaussian policy, value network, GAE, clipped surrogate, update loop.

The policy acts in units of the environment's ``action_limit`` (a = action_limit * u,
u ~ N(mu(x), sigma)); log-probabilities are of u. The clip coefficient is an argument
of the update, not a constant, because the training loop ramps it up after the model-only
warm-up (docs/architecture.md, "One iteration"); the caller scales the entropy bonus
with the ramp too.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from domcur_jax.checks import check_positive_ints
from domcur_jax.networks import MLP
from domcur_jax.normalizer import RunningStats


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    hidden: Sequence[int] = (64, 64)
    learning_rate: float = 3e-4
    epochs: int = 4
    minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2  # final clip coefficient, reached after the ramp
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    init_std: float = 0.5  # initial policy std, in units of the env's action_limit
    # Penalty on the policy mean leaving [-1, 1] (the env clips u there): coef * E[sum_i
    # relu(|mean_i| - 1)^2]. The unbounded Gaussian's mean can otherwise drift far past
    # the clip, where every sampled action is the same applied action and the exploration
    # noise stops exploring. 0 (the default) is plain PPO.
    mean_bound_coef: float = 0.0
    # Exponent beta of the exploration noise's 1/f^beta spectrum along an episode
    # (domcur_jax/noise.py): 0 (the default) is white noise, plain PPO; 1 is pink noise,
    # whose excursions keep a direction for many steps. Each step's noise is still N(0, 1),
    # so log-probabilities are unchanged. The training loop colours the noise only after
    # the model-only warm-up (docs/tuning.md#ppo).
    noise_exponent: float = 0.0

    def __post_init__(self) -> None:
        check_positive_ints({"ppo.epochs": self.epochs, "ppo.minibatches": self.minibatches})
        if not self.noise_exponent >= 0:  # also rejects NaN
            raise ValueError(f"ppo.noise_exponent must be >= 0 (0: white noise), got {self.noise_exponent!r}")


@struct.dataclass
class PPOParams:
    policy: dict
    value: dict
    log_std: jax.Array


@struct.dataclass
class Trajectories:
    """One iteration's experience, time-major (T, B, ...), as PPO learns from it."""

    inputs: jax.Array  # (T, B, input_size) normalised policy/value inputs
    actions: jax.Array  # (T, B, action_size) sampled u
    log_probs: jax.Array  # (T, B) log pi_old(u | x)
    rewards: jax.Array  # (T, B)
    terminal: jax.Array  # (T, B) bool: the episode ends after step t
    weights: jax.Array  # (T, B) 1 for usable steps, 0 for masked ones


@struct.dataclass
class PPOBatch:
    """Flat batch of N transitions for one update."""

    inputs: jax.Array  # (N, input_size) normalised policy/value inputs
    actions: jax.Array  # (N, action_size) sampled u (unscaled, unclipped)
    log_probs: jax.Array  # (N,) log pi_old(u | x)
    advantages: jax.Array  # (N,)
    returns: jax.Array  # (N,) value targets
    weights: jax.Array  # (N,) 1 for usable transitions, 0 for masked ones


def _policy_net(config: PPOConfig, action_size: int) -> MLP:
    return MLP(tuple(config.hidden), action_size, activation=nn.tanh, output_scale=0.01)


def _value_net(config: PPOConfig) -> MLP:
    return MLP(tuple(config.hidden), 1, activation=nn.tanh)


def init_params(key: jax.Array, config: PPOConfig, input_size: int, action_size: int) -> PPOParams:
    k_pi, k_v = jax.random.split(key)
    x = jnp.zeros(input_size)
    return PPOParams(
        policy=_policy_net(config, action_size).init(k_pi, x),
        value=_value_net(config).init(k_v, x),
        log_std=jnp.full(action_size, jnp.log(config.init_std)),
    )


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))


def policy_mean(params: PPOParams, config: PPOConfig, x: jax.Array) -> jax.Array:
    return _policy_net(config, params.log_std.shape[-1]).apply(params.policy, x)


def value(params: PPOParams, config: PPOConfig, x: jax.Array) -> jax.Array:
    return _value_net(config).apply(params.value, x)[..., 0]


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, u: jax.Array) -> jax.Array:
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    return jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e), axis=-1)


def action_from_noise(
    params: PPOParams, config: PPOConfig, x: jax.Array, noise: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(u, log pi(u | x)) with u = mu(x) + sigma * noise, noise ~ N(0, 1) per element
    (white, or one step of a coloured sequence: domcur_jax/noise.py)."""
    mean = policy_mean(params, config, x)
    u = mean + jnp.exp(params.log_std) * noise
    return u, gaussian_log_prob(mean, params.log_std, u)


def sample_action(
    params: PPOParams, config: PPOConfig, x: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(u, log pi(u | x)) for a batch of inputs x, with white noise drawn from key."""
    return action_from_noise(params, config, x, jax.random.normal(key, x.shape[:-1] + params.log_std.shape))


def _reverse_discounted_sum(x: jax.Array, decay: jax.Array) -> jax.Array:
    """y_t = x_t + decay_t * y_{t+1} along axis 0, with y_T = 0: one reverse scan over T."""

    def backward(carry: jax.Array, xs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        y = xs[0] + xs[1] * carry
        return y, y

    _, y = jax.lax.scan(backward, jnp.zeros_like(x[0]), (x, decay), reverse=True)
    return y


def _gae_terms(
    rewards: jax.Array, values: jax.Array, terminal: jax.Array, gamma: float, lam: float, with_return: bool
) -> tuple[jax.Array, ...]:
    """GAE split by linearity, A = A_r / sigma + A_v for rewards scaled by 1 / sigma, in one scan.

    A_r is the (gamma lam)-discounted sum of raw rewards and A_v of gamma V_{t+1} - V_t, both
    cut at terminal steps. With ``with_return`` a third channel is the discounted return
    g_t = r_t + gamma g_{t+1} (not cut at terminal steps) that sets sigma.
    """
    not_terminal = 1.0 - terminal.astype(rewards.dtype)
    trace = gamma * lam * not_terminal
    channels = [rewards, gamma * values[1:] * not_terminal - values[:-1]]
    decays = [trace, trace]
    if with_return:  # static
        channels.append(rewards)
        decays.append(jnp.full_like(rewards, gamma))
    sums = _reverse_discounted_sum(jnp.stack(channels, axis=1), jnp.stack(decays, axis=1))
    return tuple(sums[:, i] for i in range(len(channels)))


def gae(
    rewards: jax.Array, values: jax.Array, terminal: jax.Array, gamma: float, lam: float
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation along axis 0.

    rewards (T, ...), values (T+1, ...) with the bootstrap value last, terminal (T, ...)
    True where the episode ends after step t (no bootstrap). Returns (advantages, returns).
    """
    reward_part, value_part = _gae_terms(rewards, values, terminal, gamma, lam, with_return=False)
    advantages = reward_part + value_part
    return advantages, advantages + values[:-1]


def normalized_gae(
    rewards: jax.Array,
    values: jax.Array,
    terminal: jax.Array,
    weights: jax.Array,
    return_stats: RunningStats,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array, RunningStats]:
    """``gae`` of the rewards divided by the running std of discounted returns, which this batch
    (its ``weights`` > 0 steps) updates first. Returns (advantages, returns, return_stats)."""
    reward_part, value_part, discounted = _gae_terms(rewards, values, terminal, gamma, lam, with_return=True)
    return_stats = return_stats.merge(discounted, weights)
    advantages = reward_part / return_stats.std + value_part
    return advantages, advantages + values[:-1], return_stats


def _weighted_mean(x: jax.Array, w: jax.Array) -> jax.Array:
    return jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def clipped_surrogate_loss(
    log_probs: jax.Array,
    old_log_probs: jax.Array,
    advantages: jax.Array,
    clip: jax.Array | float,
    weights: jax.Array | None = None,
) -> jax.Array:
    """-E[min(rho A, clip(rho, 1-c, 1+c) A)], ties resolved to the clipped branch."""
    ratio = jnp.exp(log_probs - old_log_probs)
    unclipped = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages
    objective = jnp.where(unclipped < clipped, unclipped, clipped)
    w = jnp.ones_like(objective) if weights is None else weights
    return -_weighted_mean(objective, w)


def mean_bound_penalty(mean: jax.Array, weights: jax.Array) -> jax.Array:
    """Weighted mean over the batch of sum_i relu(|mean_i| - 1)^2 (0 inside the clip box)."""
    excess = jnp.maximum(jnp.abs(mean) - 1.0, 0.0)
    return _weighted_mean(jnp.sum(excess**2, axis=-1), weights)


def _loss(
    params: PPOParams, config: PPOConfig, batch: PPOBatch, clip: jax.Array, entropy_scale: jax.Array
) -> tuple[jax.Array, dict]:
    w = batch.weights
    adv_mean = _weighted_mean(batch.advantages, w)
    adv_std = jnp.sqrt(_weighted_mean((batch.advantages - adv_mean) ** 2, w) + 1e-8)
    advantages = (batch.advantages - adv_mean) / adv_std
    mean = policy_mean(params, config, batch.inputs)
    log_probs = gaussian_log_prob(mean, params.log_std, batch.actions)
    policy_loss = clipped_surrogate_loss(log_probs, batch.log_probs, advantages, clip, w)
    value_loss = 0.5 * _weighted_mean((value(params, config, batch.inputs) - batch.returns) ** 2, w)
    entropy = gaussian_entropy(params.log_std)
    total = (
        policy_loss
        + config.value_coef * value_loss
        - entropy_scale * config.entropy_coef * entropy
    )
    extra = {}
    if config.mean_bound_coef > 0:  # static: plain PPO computes none of it
        extra["mean_bound_loss"] = mean_bound_penalty(mean, w)
        total = total + config.mean_bound_coef * extra["mean_bound_loss"]
    approx_kl = _weighted_mean(batch.log_probs - log_probs, w)
    return total, {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        "approx_kl": approx_kl,
        **extra,
    }


def update(
    params: PPOParams,
    opt_state: optax.OptState,
    batch: PPOBatch,
    key: jax.Array,
    config: PPOConfig,
    optimizer: optax.GradientTransformation,
    clip: jax.Array | float,
    entropy_scale: jax.Array | float = 1.0,
    place: Callable[[PPOBatch], PPOBatch] = lambda mb: mb,
) -> tuple[PPOParams, optax.OptState, dict]:
    """``config.epochs`` passes over ``batch`` in ``config.minibatches`` shuffled minibatches.

    N must be divisible by ``config.minibatches`` (``train.make_train`` checks it: N depends on the env).
    ``place`` lays out each minibatch (on several devices: split over them).
    """
    n = batch.weights.shape[0]
    size = n // config.minibatches
    clip = jnp.asarray(clip)
    entropy_scale = jnp.asarray(entropy_scale)
    grad_fn = jax.value_and_grad(_loss, has_aux=True)

    def minibatch_step(carry, indices):
        params, opt_state = carry
        mb = place(jax.tree.map(lambda x: x[indices], batch))
        (_, info), grads = grad_fn(params, config, mb, clip, entropy_scale)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), info

    def epoch(carry, epoch_key):
        order = jax.random.permutation(epoch_key, n)[: size * config.minibatches]
        return jax.lax.scan(minibatch_step, carry, order.reshape(config.minibatches, size))

    (params, opt_state), infos = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, config.epochs)
    )
    return params, opt_state, jax.tree.map(jnp.mean, infos)


def learn(
    params: PPOParams,
    opt_state: optax.OptState,
    return_stats: RunningStats,
    trajectories: Trajectories,
    key: jax.Array,
    config: PPOConfig,
    optimizer: optax.GradientTransformation,
    clip: jax.Array | float,
    entropy_scale: jax.Array | float = 1.0,
    reward_normalization: bool = True,
    place: Callable[[PPOBatch], PPOBatch] = lambda mb: mb,
) -> tuple[PPOParams, optax.OptState, RunningStats, dict]:
    """One PPO iteration on time-major trajectories: GAE with the current value net (of
    optionally normalised rewards), flatten, then ``update`` (``place`` as there)."""
    t = trajectories
    values = value(params, config, t.inputs)
    values = jnp.concatenate([values, jnp.zeros_like(values[:1])])  # no bootstrap after the last step
    gamma, lam = config.gamma, config.gae_lambda
    if reward_normalization:
        advantages, returns, return_stats = normalized_gae(
            t.rewards, values, t.terminal, t.weights, return_stats, gamma, lam
        )
    else:
        advantages, returns = gae(t.rewards, values, t.terminal, gamma, lam)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    batch = PPOBatch(
        inputs=flat(t.inputs), actions=flat(t.actions), log_probs=flat(t.log_probs),
        advantages=flat(advantages), returns=flat(returns), weights=flat(t.weights),
    )
    params, opt_state, info = update(params, opt_state, batch, key, config, optimizer, clip, entropy_scale, place)
    return params, opt_state, return_stats, info
