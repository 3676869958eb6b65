"""Every term of PPO's loss, against a hand computation, and the direction each one pushes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from domcur_jax import ppo


def _batch(config, n=32, seed=0):
    params = ppo.init_params(jax.random.PRNGKey(seed), config, 3, 2)
    k_x, k_u, k_adv, k_ret, k_w = jax.random.split(jax.random.PRNGKey(seed + 1), 5)
    x = jax.random.normal(k_x, (n, 3))
    u = jax.random.normal(k_u, (n, 2))
    old_log_probs = ppo.gaussian_log_prob(ppo.policy_mean(params, config, x), params.log_std, u) \
        + 0.3 * jax.random.normal(k_u, (n,))  # ratios away from 1, some of them clipped
    batch = ppo.PPOBatch(inputs=x, actions=u, log_probs=old_log_probs,
                         advantages=3.0 + 2.0 * jax.random.normal(k_adv, (n,)),
                         returns=jax.random.normal(k_ret, (n,)), weights=(jax.random.uniform(k_w, (n,)) > 0.2) * 1.0)
    return params, batch


def _hand_loss(params, config, batch, clip, entropy_scale):
    """The same loss in numpy, term by term."""
    w = np.asarray(batch.weights, np.float64)
    mean_w = lambda v: np.sum(v * w) / np.sum(w)  # noqa: E731
    a = np.asarray(batch.advantages, np.float64)
    a = (a - mean_w(a)) / np.sqrt(mean_w((a - mean_w(a)) ** 2) + 1e-8)
    mu = np.asarray(ppo.policy_mean(params, config, batch.inputs), np.float64)
    log_std = np.asarray(params.log_std, np.float64)
    z = (np.asarray(batch.actions) - mu) / np.exp(log_std)
    log_probs = np.sum(-0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi), axis=-1)
    ratio = np.exp(log_probs - np.asarray(batch.log_probs))
    surrogate = -mean_w(np.minimum(ratio * a, np.clip(ratio, 1 - clip, 1 + clip) * a))
    values = np.asarray(ppo.value(params, config, batch.inputs), np.float64)
    value_loss = 0.5 * mean_w((values - np.asarray(batch.returns)) ** 2)
    entropy = np.sum(log_std + 0.5 * np.log(2 * np.pi * np.e))
    total = surrogate + config.value_coef * value_loss - entropy_scale * config.entropy_coef * entropy
    return total, surrogate, value_loss, entropy


def test_the_loss_is_the_clipped_surrogate_plus_the_value_loss_minus_the_entropy_bonus():
    config = ppo.PPOConfig(hidden=(8,), value_coef=0.7, entropy_coef=0.05)
    params, batch = _batch(config)
    total, info = ppo._loss(params, config, batch, jnp.float32(0.2), jnp.float32(0.5))
    hand_total, surrogate, value_loss, entropy = _hand_loss(params, config, batch, 0.2, 0.5)
    assert float(info["policy_loss"]) == pytest.approx(surrogate, rel=1e-4, abs=1e-6)
    assert float(info["value_loss"]) == pytest.approx(value_loss, rel=1e-4)
    assert float(info["entropy"]) == pytest.approx(entropy, rel=1e-5)
    assert float(total) == pytest.approx(hand_total, rel=1e-4, abs=1e-6)


def test_advantages_are_normalised_so_their_scale_and_offset_do_not_matter():
    config = ppo.PPOConfig(hidden=(8,))
    params, batch = _batch(config)
    base = ppo._loss(params, config, batch, jnp.float32(0.2), jnp.float32(1.0))[1]["policy_loss"]
    moved = batch.replace(advantages=7.0 * batch.advantages - 40.0)
    again = ppo._loss(params, config, moved, jnp.float32(0.2), jnp.float32(1.0))[1]["policy_loss"]
    assert float(again) == pytest.approx(float(base), rel=1e-4, abs=1e-6)
    flipped = batch.replace(advantages=-batch.advantages)  # a sign is not an offset: it matters
    assert abs(float(ppo._loss(params, config, flipped, jnp.float32(0.2), jnp.float32(1.0))[1]["policy_loss"])
               - float(base)) > 1e-3


def _updated(config, batch_change):
    params, batch = _batch(config)
    batch = batch_change(batch)
    opt = ppo.make_optimizer(config)
    new, _, _ = ppo.update(params, opt.init(params), batch, jax.random.PRNGKey(5), config, opt, 0.2)
    return params, new, batch


def test_the_entropy_bonus_widens_the_policy_and_its_absence_leaves_it():
    no_advantage = lambda b: b.replace(advantages=jnp.zeros_like(b.advantages))  # noqa: E731
    before, after, _ = _updated(ppo.PPOConfig(hidden=(8,), entropy_coef=0.1, learning_rate=1e-2), no_advantage)
    assert np.all(np.asarray(after.log_std) > np.asarray(before.log_std) + 1e-3)
    before, after, _ = _updated(ppo.PPOConfig(hidden=(8,), entropy_coef=0.0, learning_rate=1e-2), no_advantage)
    np.testing.assert_allclose(after.log_std, before.log_std, atol=1e-6)


def test_the_value_loss_moves_the_value_net_towards_the_returns():
    config = ppo.PPOConfig(hidden=(8,), learning_rate=1e-2, epochs=8)
    to_five = lambda b: b.replace(returns=jnp.full_like(b.returns, 5.0))  # noqa: E731
    before, after, batch = _updated(config, to_five)
    error = lambda p: float(jnp.mean((ppo.value(p, config, batch.inputs) - 5.0) ** 2))  # noqa: E731
    assert error(after) < 0.8 * error(before)
