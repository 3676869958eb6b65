"""train_step's running statistics read only the episodes they should: the model's state and
target statistics skip non-finite episodes, the policy's observation normaliser also skips the
random collector's episodes."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from domcur_jax.collect import make_collect
from domcur_jax.config import ModelConfig, TrainConfig, make_model
from domcur_jax.ppo import PPOConfig
from domcur_jax.train import make_train
from envs.spots import SpotsAndHoneypots

CONFIG = TrainConfig(
    num_envs=8, model=ModelConfig(hidden=(16, 16), latent_size=2, batch_pairs=4),
    ppo=PPOConfig(hidden=(8, 8), minibatches=2, epochs=1), buffer_episodes=16,
    model_warmup=0, clip_ramp=1, model_random_fraction=0.25,  # one pair: envs 0 and 4 take random actions
)


class _NaNForSomeSpots(SpotsAndHoneypots):
    """Spots whose state turns NaN from step 3 on in every episode with xi[0] > 2."""

    def step(self, state, action):
        new = super().step(state, action)
        bad = (state.xi[0] > 2.0) & (state.t >= 3)
        return new.replace(obs=jnp.where(bad, jnp.nan, new.obs))


def _moments(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    flat = x.reshape(-1, x.shape[-1]).astype(np.float64)
    return flat.mean(0), flat.var(0), float(len(flat))


def _assert_stats(stats, x: np.ndarray) -> None:
    mean, var, count = _moments(x)
    assert float(stats.count) == count
    np.testing.assert_allclose(stats.mean, mean, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(stats.var, var, rtol=1e-3, atol=1e-5)


@pytest.fixture(scope="module")
def first_step():
    """(state after one train_step from init, the rollout it collected, the model, the env)."""
    env = _NaNForSomeSpots(episode_length=12)
    init_fn, train_step = make_train(env, CONFIG, donate_state=False)
    ts0 = init_fn(jax.random.PRNGKey(2))
    ts1, _ = train_step(ts0)
    _, k_xi, k_collect, _, _ = jax.random.split(ts0.rng, 5)
    half = CONFIG.num_envs // 2
    xi = jnp.tile(jax.vmap(env.sample_domain)(jax.random.split(k_xi, half)), (2, 1))
    random_envs = jnp.asarray(np.tile(np.arange(half) < CONFIG.model_random_pairs, 2))
    rollout = jax.device_get(jax.jit(make_collect(env, CONFIG))(ts0, k_collect, xi, random_envs))
    return ts1, rollout, make_model(env, CONFIG), np.asarray(random_envs)


def _finite(rollout) -> np.ndarray:
    return np.all(np.isfinite(rollout.obs), axis=(0, 2))  # (B,)


def test_the_case_has_masked_episodes_among_policy_and_random_ones(first_step):
    _, rollout, _, random_envs = first_step
    finite = _finite(rollout)
    assert 0 < finite.sum() < len(finite)
    assert (finite & ~random_envs).sum() < (~random_envs).sum()  # a masked policy episode
    assert (finite & random_envs).any()  # a finite random episode the policy must not see


def test_model_state_and_target_statistics_read_only_finite_episodes(first_step):
    ts, rollout, model, _ = first_step
    finite = _finite(rollout)
    obs = np.swapaxes(rollout.obs, 0, 1)[finite]  # (n, T+1, obs)
    actions = np.swapaxes(rollout.actions, 0, 1)[finite]  # (n, T, act)
    s, s_next = obs[:, :-1], obs[:, 1:]
    _assert_stats(ts.model.stats.state, s)
    _assert_stats(ts.model.stats.action, actions)
    target = s_next - np.asarray(model.base(jnp.asarray(s), jnp.asarray(actions)))
    _assert_stats(ts.model.stats.target, target)


def test_policy_observation_normaliser_reads_only_the_policys_finite_episodes(first_step):
    ts, rollout, _, random_envs = first_step
    keep = _finite(rollout) & ~random_envs
    _assert_stats(ts.obs_stats, rollout.obs[:-1][:, keep])
