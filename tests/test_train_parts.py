"""train.py's parts one by one: the reward terms, the policy update and how the episodes
join the model's statistics and buffer (``train_step`` composes them; tests/test_train.py
tests the whole step)."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from domcur_jax import rewards, train
from domcur_jax.collect import mask_nonfinite
from domcur_jax.config import ModelConfig, TrainConfig
from domcur_jax.ppo import PPOConfig
from domcur_jax.sharding import Layout

ENV = envs.make("spots", episode_length=12)
CONFIG = TrainConfig(
    num_envs=8,
    model=ModelConfig(hidden=(16, 16), latent_size=2, batch_pairs=4),
    ppo=PPOConfig(hidden=(8, 8), minibatches=2, epochs=1),
    buffer_episodes=32, model_warmup=1, clip_ramp=1,
)


@pytest.fixture(scope="module")
def trained():
    """A Trainer, a fresh state and one of its rollouts (with the valid mask)."""
    trainer = train.make_trainer(ENV, CONFIG, None, Layout())
    ts = train.init_state(trainer, jax.random.PRNGKey(0))
    rollout, valid = mask_nonfinite(jax.jit(trainer.collect)(ts, jax.random.PRNGKey(1)))
    return trainer, ts, rollout, valid


def policy_update(trainer, ts, rollout, valid, iteration):
    ts = ts.replace(iteration=jnp.asarray(iteration, jnp.int32))
    terms = train.reward_terms(trainer.method, rollout, trainer.config.reward_weights)
    return jax.jit(functools.partial(train.policy_update, trainer))(ts, rollout, terms.total, valid,
                                                                    jax.random.PRNGKey(2))


def test_reward_terms_are_the_methods_terms_with_the_configs_weights(trained):
    trainer, _, rollout, _ = trained
    terms = train.reward_terms(trainer.method, rollout, trainer.config.reward_weights)
    r_cur = rollout.eps_pre - rollout.eps_post
    expected = (CONFIG.curiosity_lambda * r_cur - CONFIG.control_cost_coef * rollout.control_cost
                - CONFIG.contact_cost_coef * rollout.contact_cost)
    np.testing.assert_allclose(terms.total, expected, rtol=1e-5, atol=1e-3)
    floored = train.reward_terms(trainer.method, rollout, dataclasses.replace(CONFIG, r_cur_min=0.0).reward_weights)
    np.testing.assert_allclose(floored.signal, CONFIG.curiosity_lambda * np.maximum(r_cur, 0.0), rtol=1e-6)


def test_policy_update_learns_only_after_the_warmup(trained):
    trainer, ts, rollout, valid = trained
    (policy, _, return_stats), info = policy_update(trainer, ts, rollout, valid, iteration=0)  # warm-up
    jax.tree.map(np.testing.assert_array_equal, (policy, return_stats), (ts.policy, ts.return_stats))
    assert all(float(v) == 0.0 for v in jax.tree.leaves(info))
    (policy, _, return_stats), info = policy_update(trainer, ts, rollout, valid, iteration=1)
    changed = jax.tree.leaves(jax.tree.map(lambda a, b: bool(np.any(a != b)), policy, ts.policy))
    assert all(changed)  # every parameter of the policy and value nets moved
    assert float(return_stats.count) > float(ts.return_stats.count)
    assert float(info["clip"]) == pytest.approx(CONFIG.ppo.clip)


def test_the_random_collector_has_no_policy_update(trained):
    _, ts, rollout, valid = trained
    trainer = train.make_trainer(ENV, dataclasses.replace(CONFIG, method="random"), None, Layout())
    learner, info = train.policy_update(trainer, ts, rollout, rollout.eps_pre, valid, jax.random.PRNGKey(2))
    assert info == {} and learner == (ts.policy, ts.policy_opt, ts.return_stats)


@pytest.mark.parametrize("invalid", [1, 5])  # either episode of pair 1 (episodes 1 and 1 + 4)
def test_remember_episodes_keeps_only_whole_valid_pairs(trained, invalid):
    trainer, ts, rollout, _ = trained
    valid = jnp.ones(CONFIG.num_envs, bool).at[invalid].set(False)
    params, buffer = train.remember_episodes(trainer, ts, rollout, valid)
    half = CONFIG.num_envs // 2
    np.testing.assert_array_equal(buffer.valid[:half], [True, False, True, True])
    assert int(buffer.num_valid()) == half - 1
    episodes = np.swapaxes(np.asarray(rollout.obs), 0, 1)  # (B, T+1, obs)
    np.testing.assert_array_equal(buffer.obs[:half, 0], episodes[:half])  # pair i: episodes i and i + B/2
    np.testing.assert_array_equal(buffer.obs[:half, 1], episodes[half:])
    # the valid episodes, and only they, joined the model's input statistics
    only_valid = trainer.model.update_stats(ts.model, jnp.asarray(episodes), jnp.swapaxes(rollout.actions, 0, 1), valid)
    jax.tree.map(np.testing.assert_array_equal, params.stats, only_valid.stats)
    everything = trainer.model.update_stats(ts.model, jnp.asarray(episodes), jnp.swapaxes(rollout.actions, 0, 1),
                                            jnp.ones_like(valid))
    assert jax.tree.leaves(jax.tree.map(lambda a, b: bool(np.any(a != b)), params.stats, everything.stats)) != \
        [False] * len(jax.tree.leaves(params.stats))
