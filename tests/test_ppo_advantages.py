"""GAE with and without reward normalisation against an independent two-pass float64 reference.

The reference first scans the discounted returns, pools them into the return statistics and
divides the rewards by the new std, then runs GAE on the scaled rewards: two loops over T.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from domcur_jax import ppo
from domcur_jax.normalizer import RunningStats

T, B = 30, 5
GAMMA, LAM = 0.95, 0.9


def _reference(rewards, values, terminal, weights, stats, gamma, lam, normalize):
    """(advantages, returns, (mean, var, count)) by plain loops in float64."""
    r = np.asarray(rewards, np.float64)
    v = np.asarray(values, np.float64)
    nt = 1.0 - np.asarray(terminal, np.float64)
    mean, var, count = (float(x) for x in (stats.mean, stats.var, stats.count))
    if normalize:
        g = np.zeros_like(r)
        acc = np.zeros(r.shape[1:])
        for t in reversed(range(len(r))):  # across episode ends: a scale, not a value target
            acc = r[t] + gamma * acc
            g[t] = acc
        w = np.asarray(weights, np.float64)
        n = w.sum()
        if n > 0:  # pooled mean and second moment of the old samples and the new ones
            new_mean = (count * mean + (w * g).sum()) / (count + n)
            m2 = count * (var + (mean - new_mean) ** 2) + (w * (g - new_mean) ** 2).sum()
            mean, var = new_mean, m2 / (count + n)
        count += n
        r = r / np.sqrt(max(var, 1e-6))
    adv = np.zeros_like(r)
    acc = np.zeros(r.shape[1:])
    for t in reversed(range(len(r))):
        delta = r[t] + gamma * v[t + 1] * nt[t] - v[t]
        acc = delta + gamma * lam * nt[t] * acc
        adv[t] = acc
    return adv, adv + v[:-1], (mean, var, count)


def _inputs(seed, reward_scale=4.0):
    rng = np.random.default_rng(seed)
    rewards = reward_scale * rng.normal(size=(T, B)) + 1.0
    values = rng.normal(size=(T + 1, B))  # the last row is a non-zero bootstrap value
    terminal = rng.uniform(size=(T, B)) < 0.2
    weights = (rng.uniform(size=(T, B)) < 0.8).astype(np.float64)
    assert terminal[:-1].sum(axis=0).min() >= 2  # several episode ends inside T in every column
    return rewards, values, terminal, weights


PRIORS = {
    "fresh": RunningStats.create(),
    "seen": RunningStats(mean=jnp.float32(0.7), var=jnp.float32(30.0), count=jnp.float32(80.0)),
}

normalized_gae = jax.jit(functools.partial(ppo.normalized_gae, gamma=GAMMA, lam=LAM))
plain_gae = jax.jit(functools.partial(ppo.gae, gamma=GAMMA, lam=LAM))


@pytest.mark.parametrize("prior", sorted(PRIORS))
def test_normalized_gae_equals_the_two_pass_reference(prior):
    stats = PRIORS[prior]
    for seed in (0, 1):
        rewards, values, terminal, weights = _inputs(seed)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        adv, ret, new_stats = normalized_gae(f32(rewards), f32(values), jnp.asarray(terminal), f32(weights), stats)
        ref_adv, ref_ret, (mean, var, count) = _reference(rewards, values, terminal, weights, stats,
                                                          GAMMA, LAM, normalize=True)
        assert np.sqrt(var) > 3.0  # the scale is far from 1, so dividing the wrong part shows
        np.testing.assert_allclose(adv, ref_adv, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(ret, ref_ret, rtol=1e-4, atol=1e-5)
        assert float(new_stats.mean) == pytest.approx(mean, rel=1e-4)
        assert float(new_stats.var) == pytest.approx(var, rel=1e-4)
        assert float(new_stats.count) == count


def test_gae_without_normalisation_equals_the_reference():
    rewards, values, terminal, weights = _inputs(2)
    adv, ret = plain_gae(jnp.asarray(rewards, jnp.float32), jnp.asarray(values, jnp.float32), jnp.asarray(terminal))
    ref_adv, ref_ret, _ = _reference(rewards, values, terminal, weights, RunningStats.create(),
                                     GAMMA, LAM, normalize=False)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("normalize", [True, False])
def test_learn_hands_update_the_reference_advantages_and_returns(monkeypatch, normalize):
    config = ppo.PPOConfig(hidden=(8,), gamma=GAMMA, gae_lambda=LAM)
    params = ppo.init_params(jax.random.PRNGKey(0), config, 3, 2)
    rewards, _, terminal, weights = _inputs(3)
    inputs = jax.random.normal(jax.random.PRNGKey(1), (T, B, 3))
    trajectories = ppo.Trajectories(
        inputs=inputs, actions=jnp.zeros((T, B, 2)), log_probs=jnp.zeros((T, B)),
        rewards=jnp.asarray(rewards, jnp.float32), terminal=jnp.asarray(terminal),
        weights=jnp.asarray(weights, jnp.float32),
    )
    seen = {}

    def spy(params, opt_state, batch, *args):
        seen["batch"] = batch
        return params, opt_state, {}

    monkeypatch.setattr(ppo, "update", spy)
    stats = PRIORS["seen"]
    optimizer = ppo.make_optimizer(config)
    _, _, new_stats, _ = ppo.learn(params, optimizer.init(params), stats, trajectories, jax.random.PRNGKey(2),
                                   config, optimizer, 0.2, reward_normalization=normalize)
    values = np.concatenate([np.asarray(ppo.value(params, config, inputs)), np.zeros((1, B))])  # no bootstrap
    ref_adv, ref_ret, (mean, var, count) = _reference(rewards, values, terminal, weights, stats,
                                                      GAMMA, LAM, normalize)
    np.testing.assert_allclose(seen["batch"].advantages, ref_adv.reshape(-1), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(seen["batch"].returns, ref_ret.reshape(-1), rtol=1e-4, atol=1e-5)
    assert (float(new_stats.mean), float(new_stats.count)) == (pytest.approx(mean, rel=1e-4), count)
    assert float(new_stats.var) == pytest.approx(var, rel=1e-4)
