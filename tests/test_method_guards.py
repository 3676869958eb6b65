"""Tests that fail when the method breaks inside train_step: the reward PPO receives, and
which episodes the non-finite mask removes."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from domcur_jax import ppo
from domcur_jax.collect import make_collect
from domcur_jax.ppo import PPOConfig
from domcur_jax.config import ModelConfig, TrainConfig
from domcur_jax.train import make_train
from envs.spots import SpotsAndHoneypots

ENV = envs.make("spots", episode_length=12)
CONFIG = TrainConfig(
    num_envs=8, model=ModelConfig(hidden=(16, 16), latent_size=2, batch_pairs=4),
    ppo=PPOConfig(hidden=(8, 8), minibatches=2, epochs=1), buffer_episodes=16,
    model_warmup=0, clip_ramp=1, control_cost_coef=0.3, contact_cost_coef=0.7, curiosity_lambda=50.0,
)


@pytest.fixture
def ppo_spy(monkeypatch):
    """Replace ppo.learn with a wrapper that returns the trajectories it was given as metrics."""
    real = ppo.learn

    def spy(params, opt_state, return_stats, trajectories, *args, **kwargs):
        params, opt_state, return_stats, info = real(params, opt_state, return_stats, trajectories, *args, **kwargs)
        return params, opt_state, return_stats, {**info, "seen_rewards": trajectories.rewards,
                                                 "seen_weights": trajectories.weights}

    monkeypatch.setattr(ppo, "learn", spy)


def _first_step_and_its_rollout(env, config):
    """train_step's metrics at iteration 0 and the rollout it collected (same keys)."""
    init_fn, train_step = make_train(env, config, donate_state=False)
    ts = init_fn(jax.random.PRNGKey(4))
    _, metrics = train_step(ts)
    _, k_xi, k_collect, _, _ = jax.random.split(ts.rng, 5)
    half = config.num_envs // 2
    xi = jnp.tile(jax.vmap(env.sample_domain)(jax.random.split(k_xi, half)), (2, 1))
    rollout = jax.jit(make_collect(env, config))(ts, k_collect, xi)
    return metrics, rollout


@pytest.mark.parametrize("method", ["domain_curiosity", "curiosity"])
def test_ppo_receives_lambda_times_the_curiosity_signal_minus_the_costs(ppo_spy, method):
    config = dataclasses.replace(CONFIG, method=method)
    metrics, r = _first_step_and_its_rollout(ENV, config)
    signal = r.eps_pre - r.eps_post if method == "domain_curiosity" else r.eps_pre
    expected = 50.0 * signal - 0.3 * r.info["control_cost"] - 0.7 * r.info["contact_cost"]
    assert float(jnp.max(jnp.abs(signal))) > 1e-3  # the signal term is not vanishing here
    np.testing.assert_allclose(metrics["seen_rewards"], expected, rtol=1e-4, atol=1e-4)


class _NaNForSomeSpots(SpotsAndHoneypots):
    """Spots whose state turns NaN from step 3 on in every episode with xi[0] > 2."""

    def step(self, state, action):
        new = super().step(state, action)
        bad = (state.xi[0] > 2.0) & (state.t >= 3)
        return new.replace(obs=jnp.where(bad, jnp.nan, new.obs))


def test_nan_masking_removes_exactly_the_episodes_that_went_nonfinite(ppo_spy):
    env = _NaNForSomeSpots(episode_length=12)
    metrics, rollout = _first_step_and_its_rollout(env, CONFIG)
    exploded = np.asarray(rollout.xi[:, 0] > 2.0)
    assert 0 < exploded.sum() < CONFIG.num_envs  # some episodes, not all
    assert int(metrics["nonfinite_episodes"]) == exploded.sum()
    weights = np.asarray(metrics["seen_weights"])  # (T, B)
    np.testing.assert_array_equal(weights, np.broadcast_to(~exploded, weights.shape).astype(np.float32))
    rewards = np.asarray(metrics["seen_rewards"])
    assert np.all(rewards[:, exploded] == 0.0) and np.all(np.isfinite(rewards))
    assert np.any(rewards[:, ~exploded] != 0.0)
